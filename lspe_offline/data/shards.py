"""``convert`` at fleet scale: shards of the bags run by datatrove, merged by LeRobot's aggregate.

The way LeRobot ported DROID: one datatrove task per slice of the input, run by
``LocalPipelineExecutor`` on one machine (``--workers N`` processes),
``SlurmPipelineExecutor`` on a cluster (an array job, and the merge as a job
after it) or ``RayPipelineExecutor``; tasks that finished are skipped on a
rerun (datatrove's ``completions/``); the shards are then merged with
``lerobot.datasets.aggregate.aggregate_datasets``.

- :func:`shard_slices` cuts the bags, in the order a one-process ``convert``
  reads them, into contiguous slices (as even in bytes as whole bags allow);
- :class:`ConvertShard` (task k) converts slice k with the one-process
  converter (:func:`~lspe_offline.data.bags_to_dataset.write_dataset`) into
  ``STAGING/shard-0000k``, which appears whole or not at all;
- :func:`merge_shards` (:class:`MergeShards` on Slurm) aggregates the shards in
  order into ``--out``, swapped into place at the end, with the combined
  ``meta/lspe_conversion.json``.

Why the merge equals a one-process conversion: every per-frame value of an
episode depends on its own bag alone (splitting, alignment, goals, hindsight,
rewards; each bag settles its own JPEG scale), so a shard writes exactly the
episodes one process writes for its bags, and ``aggregate_datasets`` shifts
the episode, frame and task indices (tasks keep their order of first
appearance) and stream-copies the AV1 videos, so the decoded frames are the
same too. The dataset statistics are LeRobot's count-weighted merge of the
shards' statistics, where one process merges episode by episode: the same
formulas, different float rounding (measured: 5e-16 relative). Only LeRobot's
own index columns differ more (:func:`mend_index_stats`; the quantiles of
``index`` by up to 1e-4 relative, LeRobot's histogram being not shift-invariant);
``tests/data/test_convert_workers.py`` holds both to these bounds.

The staging folder (``--staging``, default ``.NAME.staging`` beside ``--out``):

- ``shard-0000k/``: the dataset of shard k, with its own report and config;
- ``datatrove/shards/``: datatrove's ``completions/``, ``logs/`` and stats;
- ``errors/shard-0000k.txt``: the traceback of a shard that failed.

It is kept when a shard fails, so that a rerun (same ``--out``, same
``--staging``) converts only the shards not finished; a shard whose bags or
conversion settings changed since is converted again. After a merge it is
removed, unless ``--keep-staging`` (on Slurm the merge job removes the shards
and leaves datatrove's logs).

On a cluster (``--executor slurm`` from a login node, ``--executor ray`` with a
running Ray cluster) the bags, ``--out`` and the staging folder must be on a
filesystem every node sees; nothing else changes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import io
import itertools
import json
import logging
import os
import shutil
import sys
import threading
import time
import traceback
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from datatrove.pipeline.base import PipelineStep

from lspe_offline.bags.reader import bag_files
from lspe_offline.checkpoint import atomic_path, read_json, write_json
from lspe_offline.config import to_dict
from lspe_offline.data.bag_inputs import BagPlan, bag_fingerprint
from lspe_offline.data.bags_to_dataset import write_dataset
from lspe_offline.data.conversion_report import (
    OUTPUT,
    REPORT_FILE,
    ConvertReport,
    EpisodeSummary,
    image_summary,
    no_episode_error,
    save_report,
)
from lspe_offline.data.convert_config import ConvertConfig
from lspe_offline.data.lerobot_writer import quiet_unless_verbose
from lspe_offline.errors import LspeError
from lspe_offline.outputs import prepare_output
from lspe_offline.progress import ProgressBar

log = logging.getLogger(__name__)

#: Beside a shard's report: what the merge needs that the report does not say.
SHARD_FILE = "meta/lspe_shard.json"
#: Marks a staging folder as convert's, so that a mistyped --staging is never written into or emptied.
STAGING_MARKER = "lspe_convert_staging.json"
#: Fields of ConvertConfig that say where and how shards run, not what they hold.
EXECUTION_FIELDS = ("out", "overwrite", "progress", "workers", "executor", "staging", "keep_staging",
                    "slurm_partition", "slurm_time")


def shard_name(rank: int) -> str:
    return f"shard-{rank:05d}"


def shard_count(cfg: ConvertConfig, bags: int) -> int:
    """Shards of ``bags`` bags: one per worker, at most one per bag; on a cluster with ``workers`` 1,
    one per bag."""
    wanted = bags if cfg.executor != "local" and cfg.workers == 1 else cfg.workers
    return max(1, min(wanted, bags))


def shard_slices(sizes: Sequence[int], shards: int) -> list[tuple[int, int]]:
    """Contiguous ``[lo, hi)`` slices of bags of ``sizes`` bytes: ``shards`` of them (at most one per
    bag), none empty, each cut at the bag boundary nearest its share of the bytes."""
    n = max(1, min(shards, len(sizes)))
    total = sum(sizes) or 1
    ends, acc = [], 0
    for size in sizes:
        acc += size
        ends.append(acc)
    cuts = [0]
    for k in range(1, n):
        nearest = min(range(len(ends)), key=lambda i: abs(ends[i] - k * total / n)) + 1
        cuts.append(min(max(nearest, cuts[-1] + 1), len(sizes) - (n - k)))
    cuts.append(len(sizes))
    return list(itertools.pairwise(cuts))


def shard_config(cfg: ConvertConfig) -> ConvertConfig:
    """``cfg`` as one shard converts with it: in one process, quietly, the execution fields at rest."""
    rest = {f.name: f.default for f in dataclasses.fields(ConvertConfig) if f.name in EXECUTION_FIELDS}
    # Shards side by side would draw their bars over each other: the parent draws one of shards.
    return dataclasses.replace(cfg, **{**rest, "progress": False})


def _plain(value: Any) -> Any:
    """``value`` as it reads back from JSON (tuples become lists)."""
    return json.loads(json.dumps(value))


# --- one shard ----------------------------------------------------------------------------


@contextlib.contextmanager
def _warnings_held() -> Iterator[None]:
    """The library's warnings stay in the shard's report (the merge logs them once, in order), and
    do not reach the worker's stderr (Python's last-resort handler) on the way."""
    logger = logging.getLogger("lspe_offline")
    null, propagate = logging.NullHandler(), logger.propagate
    logger.addHandler(null)
    logger.propagate = False
    try:
        yield
    finally:
        logger.propagate = propagate
        logger.removeHandler(null)


def _quiet_datatrove() -> None:
    """datatrove logs every task's start, pipeline and stats to stderr (loguru); the report says what
    matters, and a failed shard leaves its traceback in ``errors/``."""
    from loguru import logger

    logger.disable("datatrove")


def convert_shard(plans: Sequence[BagPlan], cfg: ConvertConfig, robot_type: str | None, staging: Path,
                  rank: int) -> ConvertReport:
    """Convert ``plans``' bags into ``staging/shard-<rank>`` (whole or not at all) with the one-process
    converter. A shard of no episode is kept, empty: the merge leaves it out."""
    root = staging / shard_name(rank)  # atomic_path clears what an attempt killed mid-write left
    cfg = shard_config(cfg)
    started = time.perf_counter()
    with _warnings_held(), atomic_path(root) as tmp:
        report, decoder = write_dataset(plans, tmp, cfg, robot_type)
        report.out = str(root)
        report.seconds = time.perf_counter() - started
        save_report(tmp, cfg, report)
        write_json(tmp / SHARD_FILE, {"rank": rank, "undecodable_images": decoder.undecodable})
    return report


class ConvertShard(PipelineStep):
    """datatrove step: task ``rank`` converts its slice of the bags (:func:`convert_shard`)."""

    name = "convert a shard of the bags"
    type = "lspe-offline"

    def __init__(self, plans: Sequence[BagPlan], slices: Sequence[tuple[int, int]], cfg: ConvertConfig,
                 robot_type: str | None, staging: Path, quiet: bool = True):
        super().__init__()
        self.plans, self.slices, self.cfg = list(plans), list(slices), cfg
        self.robot_type, self.staging, self.quiet = robot_type, Path(staging), quiet

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Unpickled in the worker before datatrove sets up the task's logging: quiet it from the start.
        self.__dict__.update(state)
        if self.quiet:
            _quiet_datatrove()

    def run(self, data: Any = None, rank: int = 0, world_size: int = 1) -> None:
        lo, hi = self.slices[rank]
        plans = self.plans[lo:hi]
        where = f"shard {rank + 1} of {len(self.slices)}"
        try:
            convert_shard(plans, self.cfg, self.robot_type, self.staging, rank)
        except Exception as exc:  # noqa: BLE001 - said in one line; the traceback kept in a file
            trace = self.staging / "errors" / f"{shard_name(rank)}.txt"
            trace.parent.mkdir(parents=True, exist_ok=True)
            trace.write_text(traceback.format_exc())
            if isinstance(exc, LspeError):
                raise LspeError(f"{exc} ({where}; finished shards are kept in {self.staging} "
                                "for a rerun)") from None
            bags = f"{plans[0].path}" + (f" .. {plans[-1].path}" if len(plans) > 1 else "")
            raise LspeError(f"{where} ({bags}) failed: {type(exc).__name__}: {exc} "
                            f"(traceback in {trace})") from None


# --- the merge ----------------------------------------------------------------------------


def combined_report(reports: Sequence[dict[str, Any]], out: Path, cfg: ConvertConfig) -> ConvertReport:
    """The shards' reports, in order, as one conversion's: sums, maxima, frame-weighted mean alignment
    error, lists concatenated, episode indices continued."""
    report = ConvertReport(out=str(out))
    summed = ("episodes", "frames", "frames_dropped", "corrupt_images", "episodes_skipped",
              "truncated_at_goal", "messages_read", "messages_outside_episodes", "bytes_total",
              "bytes_unread", "messages_salvaged")
    aligned_ms = 0.0
    cameras: set[tuple[int, int]] = set()
    for shard in reports:
        for summary in shard["episode_summaries"]:
            report.episode_summaries.append(
                EpisodeSummary(**{**summary, "episode_index": report.episodes + summary["episode_index"]}))
        for name in summed:
            setattr(report, name, getattr(report, name) + shard[name])
        for name in ("worst_align_error_ms", "worst_odometry_error_ms"):
            setattr(report, name, max(getattr(report, name), shard[name]))
        for name in ("truncated_files", "warnings", "episode_lengths", "sources"):
            getattr(report, name).extend(shard[name])
        aligned_ms += shard["mean_align_error_ms"] * shard["frames"]
        cameras |= {(h, w) for h, w in shard["images"].get("camera_sizes", [])}
    report.mean_align_error_ms = aligned_ms / report.frames if report.frames else 0.0
    report.images = image_summary(cfg, cameras)
    return report


#: Columns LeRobot numbers across the dataset: a shard's statistics of them count from its own 0.
INDEX_COLUMNS = ("index", "episode_index", "task_index")


def mend_index_stats(root: Path) -> None:
    """Refold the statistics of :data:`INDEX_COLUMNS` in ``meta/stats.json`` from the episodes'.

    ``aggregate_datasets`` merges the shards' dataset statistics (count-weighted, as one process
    folds its episodes'), which is right for the recorded features, but it leaves the index columns
    as each shard numbered them. The per-episode statistics it writes are shifted and remapped, so
    folding those in episode order, as one process does, mends them.
    """
    import pyarrow.parquet as pq
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import load_stats, write_stats

    stats = load_stats(root)
    columns = [f"stats/{name}/" for name in INDEX_COLUMNS]
    rows = [row for path in sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
            for row in pq.read_table(path).to_pylist()]
    folded: dict[str, dict[str, Any]] | None = None
    for row in sorted(rows, key=lambda r: r["episode_index"]):
        episode: dict[str, dict[str, Any]] = {}
        for column, value in row.items():
            if column.startswith(tuple(columns)):
                feature, stat = column[len("stats/"):].rsplit("/", 1)
                episode.setdefault(feature, {})[stat] = np.asarray(value)
        folded = episode if folded is None else aggregate_stats([folded, episode])
    if stats is not None and folded:
        write_stats({**stats, **folded}, root)


def merge_shards(plans: Sequence[BagPlan], shards: int, staging: Path, out: Path, cfg: ConvertConfig,
                 started: float | None = None) -> ConvertReport:
    """Aggregate the shards, in order, into ``out`` (swapped into place at the end), with the combined
    report; logs the shards' warnings. ``started``: the conversion's start (``time.perf_counter``) in
    this process; None adds up the shards' own seconds (a merge job on a cluster)."""
    from lerobot.datasets.aggregate import aggregate_datasets

    merging = time.perf_counter()
    roots = [staging / shard_name(k) for k in range(shards)]
    reports = [read_json(root / REPORT_FILE) for root in roots]
    undecodable = sum(read_json(root / SHARD_FILE)["undecodable_images"] for root in roots)
    full = [root for root, shard in zip(roots, reports) if shard["episodes"] > 0]
    if not full:
        raise no_episode_error(plans, cfg, undecodable)
    prepare_output(out, OUTPUT, overwrite=cfg.overwrite)  # again: a cluster's merge runs long after
    with atomic_path(out) as tmp:
        # aggregate_datasets draws tqdm bars on sys.stderr (without --progress they go nowhere) and logs
        # each of its stages at INFO (below WARNING unless -v: the report says what it made).
        bars = contextlib.redirect_stderr(io.StringIO()) if not cfg.progress else contextlib.nullcontext()
        try:
            with bars, quiet_unless_verbose("lerobot.datasets.aggregate"):
                aggregate_datasets([cfg.repo_id] * len(full), cfg.repo_id, roots=full, aggr_root=tmp)
        except ValueError as exc:
            raise LspeError(f"{out}: merging the shards in {staging} failed: {exc}") from None
        mend_index_stats(tmp)
        report = combined_report(reports, out, cfg)
        report.seconds = (time.perf_counter() - started if started is not None else
                          sum(shard["seconds"] for shard in reports) + time.perf_counter() - merging)
        save_report(tmp, cfg, report)
    if not cfg.keep_staging:
        for root in roots:
            shutil.rmtree(root, ignore_errors=True)
    for warning in report.warnings:
        log.warning("%s", warning)
    return report


class MergeShards(PipelineStep):
    """datatrove step of one task, run after the shards' (Slurm): :func:`merge_shards`."""

    name = "merge the shards"
    type = "lspe-offline"

    def __init__(self, plans: Sequence[BagPlan], shards: int, staging: Path, out: Path, cfg: ConvertConfig):
        super().__init__()
        self.plans, self.shards, self.staging, self.out, self.cfg = list(plans), shards, staging, out, cfg

    def run(self, data: Any = None, rank: int = 0, world_size: int = 1) -> None:
        report = merge_shards(self.plans, self.shards, self.staging, self.out, self.cfg)
        print(report.format())  # into the job's log, which is all a cluster's merge has to say it


# --- the executors ------------------------------------------------------------------------


@dataclass
class SubmittedReport(ConvertReport):
    """A conversion a cluster took (executor slurm): what was submitted; ``out`` appears later."""

    jobs: str = ""
    logs: str = ""

    def format(self) -> str:
        return (f"{self.out}: submitted {self.jobs}; the dataset appears when the merge job ends "
                f"(logs in {self.logs}; rerun the same command to resubmit unfinished shards)")


def executors(cfg: ConvertConfig, convert_step: ConvertShard, merge_step: MergeShards, shards: int,
              logs: Path) -> tuple[Any, Any]:
    """datatrove executors of the shards (``shards`` tasks) and, on Slurm, of the merge after them
    (None elsewhere: the merge runs here once the executor returns). Cluster executors are imported
    only when asked for, and say in one line what they need."""
    if cfg.executor == "local":
        from datatrove.executor import LocalPipelineExecutor

        return LocalPipelineExecutor(pipeline=[convert_step], tasks=shards, workers=min(cfg.workers, shards),
                                     logging_dir=str(logs / "shards")), None
    if cfg.executor == "ray":
        if importlib.util.find_spec("ray") is None:
            raise LspeError("--executor ray needs the ray package on this machine and the workers "
                            "(pip install 'ray[default]'), and a running cluster (ray start)")
        from datatrove.executor.ray import RayPipelineExecutor

        return RayPipelineExecutor(pipeline=[convert_step], tasks=shards, workers=-1,
                                   logging_dir=str(logs / "shards"), cpus_per_task=2), None
    if cfg.executor == "slurm":
        if not cfg.slurm_partition:
            raise LspeError("--executor slurm needs --slurm-partition (sinfo lists them)")
        from datatrove.executor.slurm import SlurmPipelineExecutor

        venv = Path(sys.prefix) / "bin" / "activate"
        common = {"partition": cfg.slurm_partition, "time": cfg.slurm_time,
                  # a shard decodes JPEGs on a thread pool beside the reader and the AV1 encoder
                  "cpus_per_task": 2, "mem_per_cpu_gb": 4,
                  "venv_path": str(venv) if sys.prefix != sys.base_prefix and venv.is_file() else None}
        convert_jobs = SlurmPipelineExecutor(pipeline=[convert_step], tasks=shards, workers=-1,
                                             job_name="lspe_convert", logging_dir=str(logs / "shards"),
                                             **common)
        merge_job = SlurmPipelineExecutor(pipeline=[merge_step], tasks=1, depends=convert_jobs,
                                          job_name="lspe_convert_merge", logging_dir=str(logs / "merge"),
                                          **common)
        return convert_jobs, merge_job
    raise LspeError(f"config field 'executor': one of local, slurm, ray, got {cfg.executor!r}")


# --- the staging folder -------------------------------------------------------------------


def claim_staging(staging: Path, out: Path) -> None:
    """Make ``staging`` convert's with its marker; a folder with other things in it and no marker is
    refused."""
    marker = staging / STAGING_MARKER
    if staging.exists() and not staging.is_dir():
        raise LspeError(f"{staging}: is a file; --staging names a folder")
    if staging.is_dir() and any(staging.iterdir()) and not marker.is_file():
        raise LspeError(f"{staging}: not a convert staging folder (no {STAGING_MARKER}); "
                        "choose another --staging")
    try:
        staging.mkdir(parents=True, exist_ok=True)
        write_json(marker, {"out": str(out.resolve())})
    except OSError as exc:
        raise LspeError(f"{staging}: cannot write the staging folder ({exc.strerror or exc})") from None


def remove_staging(staging: Path) -> None:
    """Remove what convert put in ``staging``, and the folder if nothing else is left in it."""
    shards = [p.name for pattern in ("shard-*", ".shard-*") for p in staging.glob(pattern)]  # and leftovers
    for name in ("datatrove", "errors", STAGING_MARKER, *shards):
        path = staging / name
        if path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        staging.rmdir()


def completion(logs: Path, rank: int) -> Path:
    """datatrove's mark of a finished task."""
    return logs / "shards" / "completions" / f"{rank:05d}"


def forget_stale_shards(staging: Path, plans: Sequence[BagPlan], slices: Sequence[tuple[int, int]],
                        cfg: ConvertConfig) -> list[int]:
    """Un-mark the finished shards that no longer hold their slice as ``cfg`` converts it (other bags,
    a bag changed, other settings, or the shard's folder gone); returns the shards still finished."""
    logs = staging / "datatrove"
    settings = _plain(to_dict(shard_config(cfg)))
    finished = []
    for rank, (lo, hi) in enumerate(slices):
        done = completion(logs, rank)
        if not done.is_file():
            continue
        report_path = staging / shard_name(rank) / REPORT_FILE
        try:
            saved = json.loads(report_path.read_text())
        except (OSError, ValueError):
            saved = {}
        if (saved.get("config") == settings
                and saved.get("sources") == _plain([bag_fingerprint(p.path) for p in plans[lo:hi]])):
            finished.append(rank)
            continue
        done.unlink()
        shutil.rmtree(staging / shard_name(rank), ignore_errors=True)
    return finished


# --- the conversion -----------------------------------------------------------------------


@contextlib.contextmanager
def _forkserver() -> Iterator[None]:
    """Local workers and datatrove's queue manager start from a forkserver with the converter imported.

    The workers fork from it with the seconds of torch and LeRobot imports already paid (once); the
    manager, which datatrove starts in the default context (fork on Linux), no longer forks this
    multi-threaded process.
    """
    import multiprocess

    multiprocess.set_forkserver_preload(["__main__", "lspe_offline.data.shards",
                                         "lerobot.datasets.lerobot_dataset"])
    previous = multiprocess.get_start_method(allow_none=True)
    multiprocess.set_start_method("forkserver", force=True)
    try:
        yield
    finally:
        multiprocess.set_start_method(previous, force=True)


def finished_shards(logs: Path, shards: int) -> int:
    try:
        names = set(os.listdir(logs / "shards" / "completions"))
    except FileNotFoundError:
        return 0
    return sum(f"{rank:05d}" in names for rank in range(shards))


@contextlib.contextmanager
def _shard_progress(logs: Path, shards: int, enabled: bool) -> Iterator[None]:
    """A bar of finished shards, read from datatrove's completions while the executor runs."""
    bar = ProgressBar(total=shards, initial=finished_shards(logs, shards), unit="shard",
                      desc="convert shards", disable=None if enabled else True, leave=False)
    stop = threading.Event()

    def watch() -> None:
        while not stop.wait(0.5):
            bar.update(finished_shards(logs, shards) - bar.n)

    thread = threading.Thread(target=watch, name="lspe-shard-progress", daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
        bar.close()


@contextlib.contextmanager
def _datatrove_logging(quiet: bool) -> Iterator[None]:
    if not quiet:
        yield
        return
    from loguru import logger

    _quiet_datatrove()
    try:
        yield
    finally:
        logger.enable("datatrove")


def convert_in_shards(plans: Sequence[BagPlan], out: Path, cfg: ConvertConfig,
                      robot_type: str | None) -> ConvertReport:
    """Convert ``plans`` in shards on ``cfg.executor`` and merge them into ``out``
    (:func:`~lspe_offline.data.convert.convert` has checked ``out`` and resolved the bags' topics)."""
    started = time.perf_counter()
    sizes = [sum(f.stat().st_size for f in bag_files(plan.path)) for plan in plans]
    slices = shard_slices(sizes, shard_count(cfg, len(plans)))
    staging = Path(cfg.staging) if cfg.staging else out.parent / f".{out.name}.staging"
    logs = staging / "datatrove"
    quiet = cfg.executor != "slurm" and not log.isEnabledFor(logging.DEBUG)
    convert_step = ConvertShard(plans, slices, cfg, robot_type, staging, quiet=quiet)
    merge_step = MergeShards(plans, len(slices), staging, out, cfg)
    convert_jobs, merge_job = executors(cfg, convert_step, merge_step, len(slices), logs)
    if merge_job is not None and shutil.which("sbatch") is None:
        raise LspeError("--executor slurm: no sbatch on PATH; run convert on the cluster's login node")
    claim_staging(staging, out)
    shutil.rmtree(logs / "merge", ignore_errors=True)  # the merge always runs again
    shutil.rmtree(staging / "errors", ignore_errors=True)
    finished = forget_stale_shards(staging, plans, slices, cfg)
    log.info("convert: %d bags in %d shards (%s executor%s); %d already converted; staging %s",
             len(plans), len(slices), cfg.executor,
             f", {min(cfg.workers, len(slices))} workers" if cfg.executor == "local" else "",
             len(finished), staging)
    if merge_job is not None:
        merge_job.run()  # submits the shards' array job, then the merge job to run after it
        return SubmittedReport(out=str(out), logs=str(logs),
                               jobs=f"{len(slices) - len(finished)} shard jobs ({convert_jobs.job_id}) "
                                    f"and a merge job ({merge_job.job_id})")
    if cfg.executor == "ray":
        import ray

        if not ray.is_initialized():
            ray.init()  # the cluster RAY_ADDRESS names, else one on this machine
    local = _forkserver() if cfg.executor == "local" else contextlib.nullcontext()
    with _datatrove_logging(quiet), local, _shard_progress(logs, len(slices), cfg.progress):
        convert_jobs.run()
    unfinished = [rank for rank in range(len(slices)) if not completion(logs, rank).is_file()]
    if unfinished:
        raise LspeError(f"{len(unfinished)} of {len(slices)} shards did not finish (shard "
                        f"{unfinished[0] + 1} first; tracebacks in {staging / 'errors'}, logs in "
                        f"{logs / 'shards' / 'logs'}); rerun to convert only those")
    report = merge_shards(plans, len(slices), staging, out, cfg, started)
    if not cfg.keep_staging:
        remove_staging(staging)
    return report
