"""What every verb shares: its parser from its module's declarations, config resolution, the ``--out`` rule.

A verb module declares, and this module does the rest:

``HELP``         its line in ``lspe-offline --help`` (and ``DESCRIPTION``, its ``--help``, when longer);
``CONFIG``       ``"package.module:Class"``, its config dataclass: one flag per field and ``--config FILE``;
``REQUIRED``     the fields a user must give (flag or YAML), each with a hint of what to pass;
``JSON``         the help of its ``--json`` flag, when it has one;
``add_arguments(parser)``  anything else (a positional argument);
``output_spec(cfg)``       what it writes at ``cfg.out`` (None: nothing to claim): the verb gets
                 ``--overwrite``, and its ``--out`` is claimed before it runs;
``run(cfg, args)``         the work, on the resolved config.

Kept free of torch and of the library's stages, so that listing the verbs
(``lspe-offline --help``) imports nothing heavy: ``CONFIG`` is imported when
the verb is registered in full, a stage inside ``run`` and ``output_spec``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import importlib
import io
import os
from pathlib import Path
from types import ModuleType
from typing import Any

from lspe_offline.config import add_config_arguments, config_from_args
from lspe_offline.outputs import INPUT_FIELDS, OutputSpec, prepare_output, refuse_output_in_inputs

#: What --help says of the --overwrite flag every writing verb has.
OVERWRITE_HELP = ("replace an existing --out written by this verb (never a folder it did not write); "
                  "without it, an existing non-empty --out is an error")


def config_class(verb: ModuleType) -> type:
    """The verb's config dataclass, imported from its ``CONFIG`` (``"package.module:Class"``)."""
    module, name = verb.CONFIG.split(":")
    return getattr(importlib.import_module(module), name)


def register(subparsers: Any, name: str, verb: ModuleType) -> argparse.ArgumentParser:
    """Verb ``name``'s parser, from what its module declares (this module's docstring).

    The common options (``--out``, ``--seed``, ``--device``, ``--steps``,
    ``--batch-size``) are fields of the verbs' configs, named the same in all.
    """
    parser = subparsers.add_parser(name, help=verb.HELP, description=getattr(verb, "DESCRIPTION", verb.HELP))
    add_config_arguments(parser, config_class(verb), required=tuple(getattr(verb, "REQUIRED", ())))
    if hasattr(verb, "output_spec"):
        parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)
    if hasattr(verb, "JSON"):
        parser.add_argument("--json", action="store_true", help=verb.JSON)
    if hasattr(verb, "add_arguments"):
        verb.add_arguments(parser)
    parser.set_defaults(func=functools.partial(run_verb, verb))
    return parser


def _rank_zero() -> bool:
    """Rank 0 under torchrun, or no launcher: read from the launcher's ``RANK`` (lspe_offline.distributed
    imports torch, which ``info`` never needs)."""
    return os.environ.get("RANK", "0") == "0"


def run_verb(verb: ModuleType, args: argparse.Namespace) -> int:
    """Resolve the verb's config (default < ``--config`` < flags), claim its ``--out``, run it."""
    cfg = config_from_args(config_class(verb), args, required=getattr(verb, "REQUIRED", {}))
    refuse_output_in_inputs(getattr(cfg, "out", None),
                            {name: getattr(cfg, name, getattr(args, name, None)) for name in INPUT_FIELDS})
    spec = verb.output_spec(cfg) if hasattr(verb, "output_spec") else None
    if spec is not None:
        resumable = any(f.name == "resume" for f in dataclasses.fields(cfg))
        claim_output(cfg.out, spec, args, resume=resumable and cfg.resume, resume_flag=resumable)
    if not _rank_zero():
        # Under torchrun every process runs the verb; rank 0 alone prints its summary.
        with contextlib.redirect_stdout(io.StringIO()):
            return verb.run(cfg, args)
    return verb.run(cfg, args)


def claim_output(path: str | Path, spec: OutputSpec, args: argparse.Namespace, resume: bool = False,
                 resume_flag: bool = False) -> Path:
    """:func:`~lspe_offline.outputs.prepare_output` with the verb's ``--overwrite``."""
    if not _rank_zero():
        return Path(path)  # under torchrun rank 0 checks and clears --out (lspe_offline.distributed)
    return prepare_output(path, spec, overwrite=bool(getattr(args, "overwrite", False)), resume=resume,
                          resume_flag=resume_flag)
