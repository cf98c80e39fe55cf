"""Configs as dataclasses: defaults in code, overrides from YAML and the command line.

Every stage of the pipeline has one flat config dataclass. Each field carries a
one-line docstring (a string literal right under it), which becomes its
``--help`` text. The precedence is: dataclass default < ``--config FILE`` <
explicit command-line flag. The resolved config is written next to every output
with :func:`save_config`, so any result can be traced back to what made it.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import json
import logging
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from lspe_offline.errors import LspeError

log = logging.getLogger(__name__)

C = TypeVar("C")

CONFIG_FILENAME = "config.yaml"


class ConfigError(LspeError, ValueError):
    """A config file or override that does not fit its dataclass."""


def field_docs(cls: type) -> dict[str, str]:
    """The one-line docstrings written under each field of a dataclass (and its bases)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
        for node, nxt in zip(body, body[1:]):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _resolved_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _base_type(tp: Any) -> tuple[Any, bool]:
    """Strip ``Optional``: returns (inner type, allows None)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def coerce(value: Any, tp: Any, name: str) -> Any:
    """Convert a YAML or command-line value to a field's declared type."""
    inner, optional = _base_type(tp)
    if value is None or (optional and isinstance(value, str) and value.lower() in ("none", "null")):
        if optional or value is None:
            return None
    origin = typing.get_origin(inner)
    try:
        if inner is bool:
            if isinstance(value, bool):
                return value
            text = str(value).lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off"):
                return False
            raise ValueError(f"not a boolean: {value!r}")
        if inner in (int, float, str):
            if inner is int and isinstance(value, float) and not value.is_integer():
                raise ValueError(f"not an integer: {value!r}")
            return inner(value)
        if inner is Path:
            return Path(value)
        if origin in (list, tuple):
            (item_tp, *_) = typing.get_args(inner) or (str,)
            if isinstance(value, str):
                value = [v for v in value.split(",") if v != ""]
            items = [coerce(v, item_tp, name) for v in value]
            return tuple(items) if origin is tuple else items
        if origin is typing.Literal:
            choices = typing.get_args(inner)
            if value not in choices:
                raise ValueError(f"must be one of {', '.join(map(str, choices))}, got {value!r}")
            return value
        if origin is dict or inner is dict:
            if isinstance(value, str):
                value = json.loads(value)
            return dict(value)
    except (TypeError, ValueError, json.JSONDecodeError) as exc:
        raise ConfigError(f"config field '{name}': {exc}") from None
    return value


def from_dict(cls: type[C], data: dict[str, Any], source: str = "config") -> C:
    """Build a config from a mapping, rejecting unknown keys by name."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{source}: unknown field(s) {', '.join(unknown)} for {cls.__name__}; "
            f"known: {', '.join(sorted(names))}"
        )
    hints = _resolved_types(cls)
    return cls(**{k: coerce(v, hints[k], k) for k, v in data.items()})


def load_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config fields at the top level")
    return data


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, YAML/JSON-safe mapping of a config."""

    def plain(v: Any) -> Any:
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, tuple):
            return [plain(x) for x in v]
        if isinstance(v, list):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return {f.name: plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def save_config(cfg: Any, out_dir: str | Path, filename: str = CONFIG_FILENAME) -> Path:
    """Write the resolved config beside an output."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / filename
    path.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    return path


# --- command line -----------------------------------------------------------------

#: Options every verb spells the same way; the verbs' configs use these field names.
COMMON_SHORT = {"out": "-o"}


def add_config_arguments(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """Add ``--config FILE`` and one ``--field-name`` flag per dataclass field.

    Flags default to ``argparse.SUPPRESS`` so that only what the user typed
    overrides the YAML file and the dataclass defaults.
    """
    parser.add_argument("--config", type=Path, default=None, help="YAML file of config fields")
    docs = field_docs(cls)
    hints = _resolved_types(cls)
    group = parser.add_argument_group(f"{cls.__name__} fields (YAML keys of the same name)")
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        flag = "--" + f.name.replace("_", "-")
        names = [flag] + ([COMMON_SHORT[f.name]] if f.name in COMMON_SHORT else [])
        inner, _ = _base_type(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None  # type: ignore[misc]
        )
        help_text = docs.get(f.name, "")
        help_text = f"{help_text} (default: {default})".strip()
        kwargs: dict[str, Any] = {"default": argparse.SUPPRESS, "help": help_text, "dest": f.name}
        if typing.get_origin(inner) is typing.Literal:
            kwargs["choices"] = typing.get_args(inner)
        if inner is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        group.add_argument(*names, **kwargs)


def config_from_args(cls: type[C], args: argparse.Namespace) -> C:
    """Resolve a config: defaults, then ``--config`` YAML, then explicit flags."""
    data: dict[str, Any] = {}
    source = "command line"
    if getattr(args, "config", None) is not None:
        data.update(load_yaml(args.config))
        source = str(args.config)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    for name in names:
        if name in vars(args):
            data[name] = getattr(args, name)
    return from_dict(cls, data, source=source)


def resolve_device(device: str) -> str:
    """``auto`` picks CUDA when there is one; the others pass through after a check."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for, but torch sees no CUDA device")
    return device
