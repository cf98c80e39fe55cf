"""The shared test doubles offer nothing the real classes lack (and the check that says so can fail).

A duck-typed stand-in with an attribute the real class has not lets a test pass on a path real
data never takes; each module's own doubles are checked beside them with the same ``duck_typed``.
"""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from lspe_offline.data.cache import DecodedDataset


def test_tiny_dataset_is_a_decoded_dataset_s_subset(tiny_dataset, duck_typed):
    duck_typed(tiny_dataset(), DecodedDataset)


def test_the_check_finds_an_extra_attribute_and_a_wrong_signature(tiny_dataset, tiny_model, duck_typed):
    with pytest.raises(AssertionError, match="checksum"):
        duck_typed(SimpleNamespace(**vars(tiny_dataset()), checksum="tiny"), DecodedDataset)

    class Renamed:
        def encode(self, images):  # LSPEModel.encode takes ``obs``
            return images

    class Missing:
        def fuse(self, z):  # LSPEModel.fuse requires ``z_future`` too
            return z

    class Nested:
        config = SimpleNamespace(encoder="lspe", horizon_steps=5)

    for double, what in ((Renamed(), "encode"), (Missing(), "fuse"), (Nested(), "horizon_steps")):
        with pytest.raises(AssertionError, match=what):
            duck_typed(double, tiny_model())
