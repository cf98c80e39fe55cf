"""Configs as dataclasses: defaults in code, overrides from YAML and the command line.

Every stage of the pipeline has one flat config dataclass (flat in YAML and in
a pipeline's step keys), composed of the field groups it shares with other
stages, each defined once and inherited: :class:`RunConfig` (device, threads,
progress; :class:`DeviceConfig` alone for device),
``model.lspe.SamplingConfig`` / ``FeatureConfig`` (how the D-SPN is sampled),
``data.cache.CacheConfig``, ``sim.recorder.RecordingConfig``,
``policy.train.LearnerConfig``, ``policy.iql.IQLKnobs``,
``rewards.conv.BaselineConfig``; :func:`shared_fields` passes a group on. Each
field carries a one-line docstring (a string literal right under it), which
becomes its ``--help`` text. The precedence is: dataclass default <
``--config FILE`` < explicit command-line flag. The resolved config is written
next to every output with :func:`save_config`, so any result can be traced back
to what made it.

Not draccus (LeRobot's config library, installed with it), measured on these
configs with draccus 0.11.6: its parser spells ``--batch_size`` (not the
documented ``--batch-size``), wants ``--progress false`` for ``--no-progress``
and ``--seeds [0,1]`` for ``--seeds 0,1``, has no ``-o``, takes ``--steps -5``,
and its docstring reader finds no help for 61 of the verbs' 253 fields (those
typed ``Literal`` and every inherited one). Its ``decode`` reads the bench
configs as :func:`from_dict` does; the checks here stay one line each.

Numeric fields are checked against :data:`BOUNDS` whenever a config is built
from YAML or the command line (:func:`from_dict`), and every one must be finite
(``--beta nan``, ``beta: .inf``): one entry per field name,
since the verbs spell their common options (``steps``, ``batch_size``, ``lr``)
the same way, so ``--steps -5`` fails in every verb with the same one line.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import dataclasses
import inspect
import json
import logging
import math
import os
import re
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import yaml

from lspe_offline.checkpoint import recover, temporary_path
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


@dataclasses.dataclass(frozen=True)
class Bound:
    """The values a numeric field takes: ``low <= v <= high`` (strict where ``open_low`` / ``open_high``)."""

    low: float | None = None
    high: float | None = None
    open_low: bool = False
    open_high: bool = False

    def fits(self, value: float) -> bool:
        above = self.low is None or (value > self.low if self.open_low else value >= self.low)
        below = self.high is None or (value < self.high if self.open_high else value <= self.high)
        return above and below

    def describe(self) -> str:
        """``must be >= 1``, ``must be in (0, 1)``: what the error says."""
        if self.high is None:
            return f"must be {'>' if self.open_low else '>='} {self.low:g}"
        if self.low is None:
            return f"must be {'<' if self.open_high else '<='} {self.high:g}"
        return (f"must be in {'(' if self.open_low else '['}{self.low:g}, {self.high:g}"
                f"{')' if self.open_high else ']'}")


COUNT = Bound(1)
"""A count of things or steps: at least one."""
NON_NEGATIVE = Bound(0)
POSITIVE = Bound(0, open_low=True)
SHARE = Bound(0, 1)
"""A share, probability or discount in [0, 1]."""

#: Bounds of numeric fields by name, across every config (a list field's items are checked one by
#: one). ``Class.field`` entries are exceptions for one config and win over the plain name.
#: ``beta`` is deliberately free: a negative β turns the bonus into a penalty (a benchmark row).
BOUNDS: dict[str, Bound] = {
    **dict.fromkeys((
        "steps", "batch_size", "pretrain_steps", "pretrain_batch_size", "policy_steps",
        "policy_batch_size", "bonus_steps", "runs", "layouts", "num_samples", "ddim_steps",
        "train_ddim_steps", "diffusion_steps", "onestep_level", "curve_points", "eval_episodes",
        "eval_max_steps", "max_steps", "num_envs", "episodes", "heatmap_episodes", "frames",
        "probe_frames", "log_every", "workers", "fps", "min_episode_frames",
        "conv_channels", "conv_layers", "trunk_dim", "latent_dim", "fusion_hidden", "dspn_hidden",
        "dspn_layers", "time_embed_dim", "inverse_hidden", "horizon", "hidden_dim", "num_layers",
        "action_dim", "places", "image_width", "image_height", "track_votes", "track_patience",
        "place_cnn_steps"), COUNT),
    **dict.fromkeys((
        "seed", "seeds", "extra_seeds", "feature_seed", "threads", "save_every", "augment_pad",
        "conv_stride2_layers", "hindsight_horizon", "train_layout_episodes", "bisim_weight", "dspn_weight",
        "inverse_weight", "distance_beta", "probe_ridge", "ridge", "temperature", "jitter_ms", "gap_seconds",
        "recover", "track_window", "track_switch", "track_goal_margin", "place_spacing", "track_gain", "odom_scale_error", "odom_gyro_bias",
        "augment_color", "collision_budget", "layout_seed", "noise_sigma", "bonus_weight", "open_weight",
        "distance_weight", "turn_weight", "skip_bumps"),
        NON_NEGATIVE),
    **dict.fromkeys((
        "lr", "rnd_lr", "icm_lr", "max_weight", "lookahead", "cell", "success_radius", "camera_hz",
        "odom_hz", "cmd_hz", "max_run_seconds", "gap", "gap_s", "duration_s", "max_align_error_s",
        "map_px_per_m", "data_minutes", "minutes", "run_seconds", "replan_seconds", "cruise",
        "backoff_seconds", "operator_weight"), POSITIVE),
    **dict.fromkeys((
        "tau", "gamma", "discount", "hindsight", "success_share", "drop_prob", "icm_forward_weight"),
        SHARE),
    "image_size": Bound(16),
    "jpeg_quality": Bound(1, 100),
    "expectile": Bound(0, 1, open_low=True, open_high=True),
    "probe_holdout": Bound(0, 1, open_low=True, open_high=True),
    "holdout": Bound(0, 1, open_low=True, open_high=True),
    "EvaluateConfig.image_size": Bound(0),  # 0: the policy's training size
    # A dataset's video encoder (SVT-AV1) dies of a floating-point exception below 32 px.
    "ConvertConfig.image_size": Bound(32),
    "PretrainConfig.image_size": Bound(32),  # a bag is converted at this size
    "ScaleConfig.image_size": Bound(32, 480),
    "ReplayConfig.episodes": NON_NEGATIVE,  # episode ids, not a count
    "ReplayConfig.num_samples": Bound(2),  # Eq. 9's covariance needs two samples
    "RelabelConfig.num_samples": Bound(2),
}


def field_bound(cls: type, name: str) -> Bound | None:
    """The bound of field ``name`` of config ``cls`` (its own or a base class's exception first)."""
    for klass in cls.__mro__:
        bound = BOUNDS.get(f"{klass.__name__}.{name}")
        if bound is not None:
            return bound
    return BOUNDS.get(name)


def check_bounds(cfg: Any, source: str = "config", flags: tuple[str, ...] | set[str] = ()) -> None:
    """Raise :class:`ConfigError` on the first numeric field that is NaN or infinite (any float field, bound
    or not: ``beta: .nan`` scales every reward to NaN) or outside its :data:`BOUNDS` entry.

    A field in ``flags`` came from the command line and is named as its flag
    (``--steps must be >= 1, got -5``); any other as ``source: steps ...``.
    """
    for f in dataclasses.fields(cfg):
        bound = field_bound(type(cfg), f.name)
        value = getattr(cfg, f.name)
        if value is None or isinstance(value, bool):
            continue
        for item in value if isinstance(value, (list, tuple)) else (value,):
            if not isinstance(item, (int, float)) or isinstance(item, bool):
                continue
            name = flag_name(f.name) if f.name in flags else f"{source}: {f.name}"
            if not math.isfinite(item):  # NaN passes every comparison of a bound, and .inf most
                raise ConfigError(f"{name} must be a finite number, got {item}")
            if bound is not None and not bound.fits(item):
                raise ConfigError(f"{name} {bound.describe()}, got {item}")


def flag_name(field_name: str) -> str:
    return "--" + field_name.replace("_", "-")


def from_dict(cls: type[C], data: dict[str, Any], source: str = "config",
              flags: tuple[str, ...] | set[str] = ()) -> C:
    """Build a config from a mapping, rejecting unknown keys by name and numbers outside their bounds."""
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"{source}: unknown field(s) {', '.join(unknown)} for {cls.__name__}; "
            f"known: {', '.join(sorted(names))}"
        )
    hints = _resolved_types(cls)
    values = {}
    for k, v in data.items():
        try:
            values[k] = coerce(v, hints[k], k)
        except ConfigError as exc:
            # A value from a file names the file, as check_bounds does.
            raise (exc if k in flags or source == "config" else ConfigError(f"{source}: {exc}")) from None
    cfg = cls(**values)
    check_bounds(cfg, source, flags)
    return cfg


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


def ordered_fields(cls: type) -> list[dataclasses.Field]:
    """A config's fields as ``--help`` and a saved config list them: its own first, then those it shares
    with its bases (:class:`RunConfig`, a model's sampling, a pipeline's sizes), the run fields last."""
    inherited = {f.name for base in cls.__mro__[1:] if dataclasses.is_dataclass(base)
                 for f in dataclasses.fields(base)}
    run = run_field_names(cls)
    return sorted(dataclasses.fields(cls), key=lambda f: 2 if f.name in run else int(f.name in inherited))


def run_field_names(cls: type) -> set[str]:
    """The fields ``cls`` inherits from :class:`RunConfig` (or :class:`DeviceConfig`)."""
    return {f.name for f in dataclasses.fields(RunConfig)} & {f.name for f in dataclasses.fields(cls)} \
        if issubclass(cls, DeviceConfig) else set()


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, YAML/JSON-safe mapping of a config, in :func:`ordered_fields` order."""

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

    return {f.name: plain(getattr(cfg, f.name)) for f in ordered_fields(type(cfg))}


def save_config(cfg: Any, out_dir: str | Path, filename: str = CONFIG_FILENAME) -> Path:
    """Write the resolved config beside an output (a write that fails leaves no folder it made)."""
    out_dir = Path(out_dir)
    path = out_dir / filename
    made = not out_dir.exists()
    tmp = temporary_path(path)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        recover(path)
        tmp.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
        os.replace(tmp, path)  # kill -9 mid-write leaves the previous file whole, never half of one
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
            if made:
                out_dir.rmdir()
        raise LspeError(f"{out_dir}: cannot write {filename} ({exc.strerror or exc})") from None
    return path


def save_config_beside(cfg: Any, out_file: str | Path) -> Path:
    """Write the resolved config beside a one-file output, as ``<out>.config.yaml``."""
    out_file = Path(out_file)
    return save_config(cfg, out_file.parent, f"{out_file.name}.{CONFIG_FILENAME}")


# --- command line -----------------------------------------------------------------

#: Options every verb spells the same way; the verbs' configs use these field names.
COMMON_SHORT = {"out": "-o"}


_ROLE = re.compile(r":[a-z]+:`~?([^`]+)`")


def plain_text(doc: str) -> str:
    """A field docstring as help text: Sphinx roles and double backticks become plain words.

    ``:mod:`lspe_offline.policy.planner``` reads ``lspe_offline.policy.planner``;
    ``:class:`~a.b.C``` reads ``C`` (the tilde's short form); ````x```` reads ``x``.
    """

    def role(match: re.Match) -> str:
        target = match.group(1)
        return target.rsplit(".", 1)[-1] if match.group(0).split("`", 1)[1].startswith("~") else target

    return _ROLE.sub(role, doc).replace("``", "")


def format_default(value: Any) -> str:
    """A default as the command line spells it: lists comma-separated, None and empty as none."""
    if isinstance(value, (list, tuple)):
        return ",".join(str(v) for v in value) or "none"
    if value is None or value == "":
        return "none"
    if isinstance(value, dict):
        return json.dumps(value)
    return str(value)


def add_config_arguments(parser: argparse.ArgumentParser, cls: type, required: tuple[str, ...] = ()) -> None:
    """Add ``--config FILE`` and one ``--field-name`` flag per dataclass field.

    Flags default to ``argparse.SUPPRESS`` so that only what the user typed
    overrides the YAML file and the dataclass defaults. A field in ``required``
    has no default on the command line: :func:`config_from_args` fails without
    it (from the flag or the YAML file).
    """
    parser.add_argument("--config", type=Path, default=None, help="YAML file of config fields")
    docs = field_docs(cls)
    hints = _resolved_types(cls)
    group = parser.add_argument_group(f"{cls.__name__} fields (YAML keys of the same name)")
    run_names = run_field_names(cls)
    run_group = parser.add_argument_group("how it runs (the same in every verb)") if run_names else group
    for f in ordered_fields(cls):
        flag = flag_name(f.name)
        names = [flag] + ([COMMON_SHORT[f.name]] if f.name in COMMON_SHORT else [])
        inner, _ = _base_type(hints[f.name])
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None  # type: ignore[misc]
        )
        shown = "required" if f.name in required else f"default: {format_default(default)}"
        help_text = f"{plain_text(docs.get(f.name, ''))} ({shown})".strip()
        kwargs: dict[str, Any] = {"default": argparse.SUPPRESS, "help": help_text.replace("%", "%%"),
                                  "dest": f.name}
        if typing.get_origin(inner) is typing.Literal:
            kwargs["choices"] = typing.get_args(inner)
        if inner is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        (run_group if f.name in run_names else group).add_argument(*names, **kwargs)


def config_from_args(cls: type[C], args: argparse.Namespace,
                     required: dict[str, str] | tuple[str, ...] = ()) -> C:
    """Resolve a config: defaults, then ``--config`` YAML, then explicit flags.

    ``required`` names the fields that must come from the flag or the YAML file
    (with a hint of what to pass, when a mapping): their dataclass default is
    no sensible choice for a user.
    """
    data: dict[str, Any] = {}
    source = "command line"
    if getattr(args, "config", None) is not None:
        data.update(load_yaml(args.config))
        source = str(args.config)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    flags = {name for name in names if name in vars(args)}
    for name in flags:
        data[name] = getattr(args, name)
    hints = required if isinstance(required, dict) else dict.fromkeys(required, "")
    for name, hint in hints.items():
        if name not in data:
            raise ConfigError(f"{flag_name(name)} is required{': ' + hint if hint else ''}")
    return from_dict(cls, data, source=source, flags=flags)


@dataclasses.dataclass
class DeviceConfig:
    """Where a stage's torch work runs."""

    device: str = "auto"
    """auto, cpu or cuda[:N]."""


@dataclasses.dataclass
class RunConfig(DeviceConfig):
    """Where and how visibly a stage runs, not what it makes: the fields every torch stage spells the same
    way (its config inherits them; a pipeline passes them on to each step, and step keys leave them out)."""

    threads: int = 0
    """CPU threads for torch; 0 keeps torch's default (one per core). On a shared machine 1 is often
    faster: oversubscribed threads spin."""
    progress: bool = True
    """Show progress bars."""

    def run_fields(self) -> dict[str, Any]:
        """This config's run fields, to pass on to the config of a step it runs."""
        return shared_fields(self, RunConfig)


def shared_fields(cfg: Any, base: type) -> dict[str, Any]:
    """``cfg``'s values of the fields it inherits from ``base``, to pass on to another config that has them."""
    return {f.name: getattr(cfg, f.name) for f in dataclasses.fields(base)}


def apply_threads(threads: int) -> None:
    """``torch.set_num_threads(threads)``; 0 keeps torch's default (one per core).

    On a shared 2-core machine one thread ran pretraining at 5.5 steps/s against
    2.8 with the default: oversubscribed threads spin.
    """
    if threads > 0:
        import torch

        torch.set_num_threads(threads)


def resolve_device(device: str) -> str:
    """``auto`` picks CUDA when there is one; the others pass through after a check."""
    import torch

    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError("--device cuda was asked for, but torch sees no CUDA device")
    return device
