"""Pieces every verb shares: the common options and config resolution."""

from __future__ import annotations

import argparse
from typing import Any

from lspe_offline.config import add_config_arguments, config_from_args


def add_verb(subparsers: Any, name: str, help_text: str, config_cls: type | None = None,
             skip: tuple[str, ...] = ()) -> argparse.ArgumentParser:
    """A verb's parser; with a config class, one flag per field plus ``--config``.

    The common options (``--out``, ``--seed``, ``--device``, ``--steps``,
    ``--batch-size``) are fields of the verbs' configs, named the same in all.
    """
    parser = subparsers.add_parser(name, help=help_text, description=help_text)
    if config_cls is not None:
        add_config_arguments(parser, config_cls, skip=skip)
    return parser


def resolve(config_cls: type, args: argparse.Namespace) -> Any:
    return config_from_args(config_cls, args)
