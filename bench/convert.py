"""Bench of ``convert`` on Go2-like bags (camera 640x480 JPEG at 15 Hz, odometry 50 Hz, commands 10 Hz).

Prints, in one run on the same bag:

- convert frames/s, and the raw limit: the same mcap read + JPEG decode +
  resize + AV1 encode of the same frames done alone, with nothing else; their
  ratio (target >= 0.7); and the same against a raw limit that decodes JPEGs
  on convert's own thread pool, so that convert's parallelism is not credited
  to it;
- seconds per GB of bag (target < 60);
- peak RSS of converting a bag and one twice as long, each in its own process
  (target: flat, ratio <= 1.3), since memory is bounded by one episode;
- the speed-up of ``--workers 2`` over one process on 4 bags of ``--seconds``
  each (target >= 1.5 on 2 cores), in one process after a warm-up that also
  starts datatrove's forkserver: the forkserver's start (its imports of torch
  and LeRobot, once per process) is reported apart, as the imports are.

Usage: ``python bench/convert.py [--seconds 60] [--episode-s 30] [--workers-only]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

NS = 1_000_000_000
#: The JPEG pool size convert uses on this machine (lspe_offline.data.convert: min(4, cpus)).
JPEG_THREADS = max(1, min(4, os.cpu_count() or 1))


def write_go2_bag(path: Path, seconds: float, episode_s: float, seed: int = 0) -> int:
    """A marker-split bag of ``seconds`` of driving; returns its size in bytes."""
    from lspe_offline.bags.messages import header, yaw_quaternion
    from lspe_offline.bags.topics import CAMERA_COMPRESSED, CMD_VEL, EPISODE, ODOM
    from lspe_offline.bags.writer import BagWriter

    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 255, (480, 1280, 3), dtype=np.uint8), (9, 9), 3)
    # A panning textured scene: distinct, realistic-size JPEGs (~Go2 head camera).
    jpegs = [cv2.imencode(".jpg", base[:, 10 * i: 10 * i + 640], [cv2.IMWRITE_JPEG_QUALITY, 85])[1]
             .tobytes() for i in range(60)]
    rows: list[tuple[int, str, str, dict]] = []
    t0 = NS
    n_eps = max(1, int(round(seconds / episode_s)))
    with BagWriter(path, chunk_size=4 << 20) as w:
        for e in range(n_eps):
            start = t0 + int(e * (episode_s + 5.0) * NS)
            end = start + int(episode_s * NS)
            rows = [(start - 1_000_000, EPISODE, "std_msgs/msg/String", {"data": json.dumps(
                {"event": "start", "episode": e, "goal": [100.0, 0.0], "task": "bench"})}),
                (end + 1_000_000, EPISODE, "std_msgs/msg/String",
                 {"data": json.dumps({"event": "end", "episode": e, "success": False})})]
            for k, t in enumerate(range(start, end, NS // 10)):
                rows.append((t + 1_000_000, CMD_VEL, "geometry_msgs/msg/Twist",
                             {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                              "angular": {"x": 0.0, "y": 0.0, "z": 0.1 * np.sin(k / 10)}}))
            for k, t in enumerate(range(start, end, NS // 50)):
                rows.append((t + 2_000_000, ODOM, "nav_msgs/msg/Odometry", {
                    "header": header(t, "odom"), "child_frame_id": "base_link",
                    "pose": {"pose": {"position": {"x": 0.01 * k, "y": 0.0, "z": 0.0},
                                      "orientation": yaw_quaternion(0.0)}, "covariance": [0.0] * 36},
                    "twist": {"twist": {"linear": {"x": 0.5, "y": 0.0, "z": 0.0},
                                        "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                              "covariance": [0.0] * 36}}))
            for k, t in enumerate(range(start, end, NS // 15)):
                rows.append((t + 5_000_000, CAMERA_COMPRESSED, "sensor_msgs/msg/CompressedImage",
                             {"header": header(t, "camera"), "format": "jpeg",
                              "data": jpegs[(k + e * 7) % len(jpegs)]}))
            rows.sort(key=lambda r: r[0])
            for log_t, topic, msgtype, msg in rows:
                w.write(topic, msgtype, msg, log_t)
    return path.stat().st_size


def child_convert(bag: Path, out: Path) -> dict:
    # Library imports are a once-per-process cost, not a per-frame one: timed apart.
    t = time.perf_counter()
    import datasets  # noqa: F401
    from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: F401

    from lspe_offline.data.convert import ConvertConfig, convert

    # A first tiny conversion pays LeRobot's lazy first-use costs (torch/datasets
    # submodules it imports on the first episode): a per-process cost, reported apart.
    warm = out.parent / f"warmup_{out.name}"
    write_go2_bag(warm.with_suffix(".mcap"), 3.0, 3.0, seed=2)
    convert(warm.with_suffix(".mcap"), warm, ConvertConfig(progress=False))
    imports_s = time.perf_counter() - t
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t = time.perf_counter()
    report = convert(bag, out, ConvertConfig(progress=False))
    return {"frames": report.frames, "seconds": time.perf_counter() - t, "imports_s": imports_s,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "import_rss_mb": base_rss / 1024}


def child_workers(bags: Path, out: Path) -> dict:
    """Seconds of converting the bags in ``bags`` in one process, then with 2 workers (each after a
    warm-up of its own kind: LeRobot's first-use costs, datatrove's forkserver)."""
    from lspe_offline.data.convert import ConvertConfig, convert

    paths = sorted(bags.glob("*.mcap"))
    warm = out.parent / "warmup_bags"
    warm.mkdir(parents=True, exist_ok=True)
    for i in range(2):
        write_go2_bag(warm / f"w{i}.mcap", 3.0, 3.0, seed=10 + i)
    convert(warm, out.parent / "warmup_w1", ConvertConfig(progress=False))
    t = time.perf_counter()
    convert(warm, out.parent / "warmup_w2", ConvertConfig(progress=False, workers=2))
    startup_s = time.perf_counter() - t
    t = time.perf_counter()
    one = convert(paths, out / "workers1", ConvertConfig(progress=False))
    t1 = time.perf_counter() - t
    t = time.perf_counter()
    two = convert(paths, out / "workers2", ConvertConfig(progress=False, workers=2))
    t2 = time.perf_counter() - t
    if (one.episodes, one.frames) != (two.episodes, two.frames):
        raise SystemExit(f"2 workers made {two.episodes} episodes, {two.frames} frames; one process "
                         f"{one.episodes}, {one.frames}")
    return {"frames": one.frames, "workers1_s": t1, "workers2_s": t2, "first_workers2_s": startup_s}


def child_raw(bag: Path, out: Path, threads: int = 1) -> dict:
    """The same work with nothing else: read, decode + resize the frames convert uses, encode.

    ``threads`` > 1 decodes each episode's JPEGs on a thread pool of that size, as
    convert does (OpenCV releases the GIL), while frames are encoded in order.
    """
    from concurrent.futures import ThreadPoolExecutor

    import av
    from lerobot.configs.video import RGBEncoderConfig

    from lspe_offline.bags.reader import BagReader
    from lspe_offline.bags.topics import CAMERA_COMPRESSED, CMD_VEL, EPISODE, ODOM
    from lspe_offline.data import align
    from lspe_offline.data.image_decoder import ImageDecoder

    os.environ.setdefault("SVT_LOG", "1")
    enc = RGBEncoderConfig()
    t = time.perf_counter()
    decoder = ImageDecoder(64, fast_jpeg=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    container = av.open(str(out), "w")
    stream = container.add_stream(enc.vcodec, 10, options=enc.get_codec_options(None, as_strings=True))
    stream.pix_fmt, stream.width, stream.height = enc.pix_fmt, 64, 64
    stream.time_base = Fraction(1, 10)
    frames = 0
    pending: list = []
    pool = ThreadPoolExecutor(max_workers=threads) if threads > 1 else None

    def flush() -> None:
        # Per episode: the frames nearest a 10 Hz grid, as convert picks them.
        nonlocal frames
        if not pending:
            return
        cam_t = np.array([p[0] for p in pending], dtype=np.int64)
        grid = align.frame_grid(int(cam_t[0]), int(cam_t[-1]), 10)
        idx, _ = align.nearest(cam_t, grid)
        msgs = [pending[j][1] for j in idx]
        images = (pool.map(decoder, msgs, [CAMERA_COMPRESSED] * len(msgs)) if pool is not None
                  else (decoder(m, CAMERA_COMPRESSED) for m in msgs))
        for img in images:
            vf = av.VideoFrame.from_ndarray(img, format="rgb24")
            vf.pts = frames
            for packet in stream.encode(vf):
                container.mux(packet)
            frames += 1
        pending.clear()

    inside = False  # camera frames between an episode's start and end markers, as convert takes them
    for msg in BagReader(bag).messages([CAMERA_COMPRESSED, ODOM, CMD_VEL, EPISODE]):
        if msg.topic == CAMERA_COMPRESSED and inside:
            pending.append((msg.decoded.header.stamp.sec * NS + msg.decoded.header.stamp.nanosec,
                            msg.decoded))
        elif msg.topic == EPISODE:
            inside = b'"start"' in msg.data
            if not inside:
                flush()
    flush()
    for packet in stream.encode():
        container.mux(packet)
    container.close()
    if pool is not None:
        pool.shutdown()
    return {"frames": frames, "seconds": time.perf_counter() - t}


def run_child(kind: str, bag: Path, out: Path) -> dict:
    res = subprocess.run([sys.executable, __file__, "--child", kind, str(bag), str(out)],
                         capture_output=True, text=True, check=False,
                         env={**os.environ, "HF_HUB_OFFLINE": "1", "SVT_LOG": "1"})
    if res.returncode != 0:
        raise SystemExit(f"child {kind} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the smaller bag")
    parser.add_argument("--episode-s", type=float, default=30.0)
    parser.add_argument("--workers-only", action="store_true", help="only the --workers 2 speed-up")
    parser.add_argument("--child", nargs=3, metavar=("KIND", "BAG", "OUT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        kind, bag, out = args.child
        if kind == "convert":
            result = child_convert(Path(bag), Path(out))
        elif kind == "workers":
            result = child_workers(Path(bag), Path(out))
        else:  # raw or raw-parallel: the JPEG pool convert itself uses
            result = child_raw(Path(bag), Path(out), JPEG_THREADS if kind == "raw-parallel" else 1)
        print(json.dumps(result))
        return
    def line(name: str, value: float, target: str, ok: bool) -> None:
        print(f"RESULT {name} value={value:.3g} target={target} {'ok' if ok else 'short'}")

    with tempfile.TemporaryDirectory(prefix="bench_convert_") as tmp:
        tmp = Path(tmp)
        fleet = tmp / "fleet"
        fleet.mkdir()
        for i in range(4):
            write_go2_bag(fleet / f"go2_{i}.mcap", args.seconds, args.episode_s, seed=20 + i)
        workers = run_child("workers", fleet, tmp / "workers")
        print(f"workers: {workers}")
    speedup = workers["workers1_s"] / workers["workers2_s"]
    line("convert_workers2_speedup", speedup, ">=1.5", speedup >= 1.5)
    line("convert_workers2_first_call_s", workers["first_workers2_s"], "-", True)
    if args.workers_only:
        return
    with tempfile.TemporaryDirectory(prefix="bench_convert_") as tmp:
        tmp = Path(tmp)
        small, large = tmp / "small.mcap", tmp / "large.mcap"
        size_small = write_go2_bag(small, args.seconds, args.episode_s, seed=0)
        size_large = write_go2_bag(large, 2 * args.seconds, args.episode_s, seed=1)
        print(f"bags: {size_small / 1e6:.1f} MB ({args.seconds:g} s), "
              f"{size_large / 1e6:.1f} MB ({2 * args.seconds:g} s)")
        raw = run_child("raw", large, tmp / "raw.mp4")
        raw_par = run_child("raw-parallel", large, tmp / "raw_parallel.mp4")
        conv_large = run_child("convert", large, tmp / "ds_large")
        conv_small = run_child("convert", small, tmp / "ds_small")
        print(f"convert large: {conv_large}")
        print(f"convert small: {conv_small}")
        print(f"raw limit:     {raw}")
        print(f"raw, {JPEG_THREADS} JPEG threads: {raw_par}")
    fps = conv_large["frames"] / conv_large["seconds"]
    raw_fps = raw["frames"] / raw["seconds"]
    ratio = fps / raw_fps
    raw_par_fps = raw_par["frames"] / raw_par["seconds"]
    ratio_par = fps / raw_par_fps
    s_per_gb = conv_large["seconds"] / (size_large / 1e9)
    rss_ratio = conv_large["peak_rss_mb"] / conv_small["peak_rss_mb"]

    line("convert_fps", fps, "-", True)
    line("raw_limit_fps", raw_fps, "-", True)
    line("convert_vs_raw_ratio", ratio, ">=0.7", ratio >= 0.7)
    line("raw_limit_parallel_jpeg_fps", raw_par_fps, "-", True)
    line("convert_vs_raw_parallel_jpeg_ratio", ratio_par, ">=0.7", ratio_par >= 0.7)
    line("seconds_per_gb", s_per_gb, "<60", s_per_gb < 60)
    line("convert_process_startup_s", conv_large["imports_s"], "-", True)
    line("peak_rss_mb_small", conv_small["peak_rss_mb"], "-", True)
    line("peak_rss_mb_large", conv_large["peak_rss_mb"], "-", True)
    line("peak_rss_ratio", rss_ratio, "<=1.3", rss_ratio <= 1.3)


if __name__ == "__main__":
    main()
