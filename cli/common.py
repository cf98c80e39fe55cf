"""Pieces every verb shares: the common options, config resolution and the ``--out`` rule.

Kept free of torch and of the library's stages, so that listing the verbs
(``lspe-offline --help``) imports nothing heavy: a verb module imports its
stage inside ``register`` and ``run``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from lspe_offline.config import add_config_arguments, config_from_args
from lspe_offline.outputs import OutputSpec, prepare_output

#: What --help says of the --overwrite flag every writing verb has.
OVERWRITE_HELP = ("replace an existing --out written by this verb (never a folder it did not write); "
                  "without it, an existing non-empty --out is an error")


def add_verb(subparsers: Any, name: str, help_text: str, config_cls: type | None = None,
             skip: tuple[str, ...] = (), required: dict[str, str] | None = None,
             overwrite: bool = False, description: str | None = None) -> argparse.ArgumentParser:
    """A verb's parser; with a config class, one flag per field plus ``--config``.

    The common options (``--out``, ``--seed``, ``--device``, ``--steps``,
    ``--batch-size``) are fields of the verbs' configs, named the same in all.
    ``required`` maps the fields a user must give (flag or YAML) to a hint of
    what to pass; ``overwrite`` adds the ``--overwrite`` flag of a verb whose
    config has no such field.
    """
    parser = subparsers.add_parser(name, help=help_text, description=description or help_text)
    if config_cls is not None:
        add_config_arguments(parser, config_cls, skip=skip, required=tuple(required or ()))
    if overwrite:
        add_overwrite_flag(parser)
    parser.set_defaults(required_fields=dict(required or {}))
    return parser


def add_overwrite_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--overwrite", action="store_true", help=OVERWRITE_HELP)


def resolve(config_cls: type, args: argparse.Namespace) -> Any:
    return config_from_args(config_cls, args, required=getattr(args, "required_fields", {}))


def claim_output(path: str | Path, spec: OutputSpec, args: argparse.Namespace, resume: bool = False,
                 resume_flag: bool = False) -> Path:
    """:func:`~lspe_offline.outputs.prepare_output` with the verb's ``--overwrite``."""
    return prepare_output(path, spec, overwrite=bool(getattr(args, "overwrite", False)), resume=resume,
                          resume_flag=resume_flag)
