#!/usr/bin/env python3
"""`snakefarm convert --mapping` of a multi-camera ROS 2 recording of ≥ 1 GB against a Python peer doing the
same mapping and resampling, side by side in the same rounds (issue 20, "Speed and memory").

    python benches/ros_multicam_vs_peer.py [--dir DIR] [--seconds 80] [--bin target/debug/snakefarm] [--reps 3]
    python benches/ros_multicam_vs_peer.py --write-only [--dir DIR] [--seconds 80]

Writes (once; kept in DIR and reused when its parameters match) a rosbag2 bag directory with `rosbags` (MCAP
storage, `metadata.yaml`, uncompressed): three 320×240 cameras at 30 Hz — `/camera/front/image_raw` and
`/camera/side/image_raw` as sensor_msgs/Image rgb8 (smooth moving patterns with seeded noise, so PNG has
something to compress), `/camera/wrist/image_raw/compressed` as sensor_msgs/CompressedImage jpeg (Pillow,
quality 90) —, the follower arm's sensor_msgs/JointState at 200 Hz (7 joints, names not in natural order) and
the leader arm's at 200 Hz, CDR little-endian, `--seconds` long (80 s ≈ 1.1 GB). The mapping is
`benches/ros_multicam.toml` (the three cameras, `observation.state` and `action` by joint name, 30 fps).

Then, in each round, in turn, each a whole process timed from start to exit (CPU time user + system and peak
RSS from `os.wait4`):

- `snakefarm convert BAG --mapping benches/ros_multicam.toml --jobs 1`, then `--jobs 2`: the whole LeRobot v3
  dataset (PNG frames, Parquet, stats with quantiles, per-episode stats, episodes, card, manifest);
- `benches/ros_multicam_peer.py BAG` (rosbags reader, the same grid and tolerance, Pillow PNG at
  `compress_level=1`, the JPEG decoded and stored as PNG as ours stores it, pyarrow; no stats, no metadata:
  less work than ours).

The table gives medians over the rounds: wall, CPU, peak RSS, frames/s, MB/s of bag, and the ratios (to the
peer, wall and CPU; `--jobs 2` to `--jobs 1`, wall). On a loaded machine wall time mostly measures the wait for
a core: read the CPU column beside it. Run it with a venv that has `rosbags`, `pyarrow`, Pillow, numpy
(`tests/python/requirements.txt`).
"""
import argparse
import io
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
MAPPING = HERE / "ros_multicam.toml"
JOINTS_IN_MESSAGE = ["joint_4", "joint_2", "joint_7", "joint_1", "joint_6", "joint_3", "joint_5"]
W, H = 320, 240
CAMERA_HZ, JOINT_HZ = 30, 200
# Bump when the recording's content changes (a kept bag of another version is rewritten).
BAG_VERSION = 1


def frames(n: int, seed: int):
    """`n` distinct 320×240 RGB frames: a moving gradient and rings, plus seeded noise (±6)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    out = []
    for k in range(n):
        r = np.hypot(x - W / 2 - 40 * math.cos(k / 5 + seed), y - H / 2 - 30 * math.sin(k / 5))
        base = np.stack([(x + 3 * k + seed * 40) % 256, (y * 1.5 + 5 * k) % 256, 128 + 100 * np.sin(r / 9)], axis=-1)
        noise = rng.integers(-6, 7, size=base.shape)
        out.append(np.clip(base + noise, 0, 255).astype(np.uint8))
    return out


def jpeg(rgb) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(rgb, "RGB").save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def write_bag(bag: Path, seconds: float) -> int:
    """Writes the recording; returns the number of front camera frames."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    t0 = 1_700_000_000 * 10**9
    front = [f.reshape(-1) for f in frames(30, 1)]
    side = [f.reshape(-1) for f in frames(30, 2)]
    wrist = [np.frombuffer(jpeg(f), dtype=np.uint8) for f in frames(30, 3)]
    rng = np.random.default_rng(7)
    n_frames = int(seconds * CAMERA_HZ)
    events = []
    for i in range(n_frames):
        t = t0 + round(i * 1e9 / CAMERA_HZ)
        # The three cameras a little apart, as three drivers publish them.
        events += [(t, 0, "front"), (t + 2_000_000, 1, "side"), (t + 4_000_000, 2, "wrist")]
    for i in range(int(seconds * JOINT_HZ)):
        t = t0 + i * (10**9 // JOINT_HZ)
        events += [(t + 500_000, 3, "joints"), (t + 1_500_000, 4, "leader")]
    events.sort()
    image_t, jpeg_t, joints_t = "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/JointState"

    def header(t_ns, lag_ns, frame):
        s = t_ns - lag_ns
        return Header(stamp=Time(sec=s // 10**9, nanosec=s % 10**9), frame_id=frame)

    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {
            "front": w.add_connection("/camera/front/image_raw", image_t, typestore=ts),
            "side": w.add_connection("/camera/side/image_raw", image_t, typestore=ts),
            "wrist": w.add_connection("/camera/wrist/image_raw/compressed", jpeg_t, typestore=ts),
            "joints": w.add_connection("/joint_states", joints_t, typestore=ts),
            "leader": w.add_connection("/leader/joint_states", joints_t, typestore=ts),
        }
        counter = {k: 0 for k in conns}
        for t_ns, _, kind in events:
            n = counter[kind]
            counter[kind] += 1
            if kind in ("front", "side"):
                data = (front if kind == "front" else side)[n % 30]
                msg = T[image_t](header=header(t_ns, 30_000_000, kind), height=H, width=W, encoding="rgb8",
                                 is_bigendian=0, step=W * 3, data=data)
                w.write(conns[kind], t_ns, ts.serialize_cdr(msg, image_t))
            elif kind == "wrist":
                msg = T[jpeg_t](header=header(t_ns, 30_000_000, kind), format="jpeg", data=wrist[n % 30])
                w.write(conns[kind], t_ns, ts.serialize_cdr(msg, jpeg_t))
            else:
                q = rng.normal(size=7)
                msg = T[joints_t](header=header(t_ns, 1_000_000, ""), name=JOINTS_IN_MESSAGE, position=q,
                                  velocity=q * 0.5, effort=q * 0.1)
                w.write(conns[kind], t_ns, ts.serialize_cdr(msg, joints_t))
    return n_frames


def timed(cmd, out: Path):
    """Runs `cmd` (writing `out`, removed first): wall seconds, CPU seconds, peak RSS in MB, stdout."""
    if out.exists():
        shutil.rmtree(out)
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # wait4 gives this child's own rusage (RUSAGE_CHILDREN would mix every child waited for). The pipes are
    # small (a JSON report, a number): they do not fill before the child exits.
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    code = os.waitstatus_to_exitcode(status)
    if code not in (0, 3):
        raise SystemExit(f"{' '.join(map(str, cmd))} exited {code}:\n{stderr.decode()}")
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024, stdout


def timed_pair(cmd, outs):
    """Runs `cmd` twice at once, each writing its own `--out`: the wall seconds until both have ended."""
    procs = []
    t = time.perf_counter()
    for out in outs:
        if out.exists():
            shutil.rmtree(out)
        c = list(cmd)
        c[c.index("--out") + 1] = str(out)
        procs.append(subprocess.Popen(c, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE))
    for p in procs:
        if p.wait() not in (0, 3):
            raise SystemExit(f"{' '.join(map(str, cmd))} exited {p.returncode}:\n{p.stderr.read().decode()}")
    wall = time.perf_counter() - t
    for out in outs:
        shutil.rmtree(out)
    return wall


def ensure_bag(directory: Path, seconds: float):
    bag = directory / f"multicam-{seconds:g}s"
    stamp = directory / f"multicam-{seconds:g}s.json"
    if not stamp.is_file() or json.loads(stamp.read_text()).get("version") != BAG_VERSION:
        if bag.exists():
            shutil.rmtree(bag)
        directory.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        n = write_bag(bag, seconds)
        stamp.write_text(json.dumps({"frames": n, "version": BAG_VERSION}))
        print(f"wrote {bag} in {time.perf_counter() - t:.1f} s", flush=True)
    return bag, json.loads(stamp.read_text())["frames"]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "snakefarm-multicam-bench")
    ap.add_argument("--seconds", type=float, default=80.0)
    ap.add_argument("--bin", default="target/debug/snakefarm")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--write-only", action="store_true", help="write the recording and stop")
    ap.add_argument("--no-peer", action="store_true", help="time ours only (the table then has no peer ratios)")
    ap.add_argument("--pair", action="store_true",
                    help="also run two `--jobs 1` conversions at once each round: the machine's own limit for "
                         "two cores on this work (2 × one's wall / the pair's wall), the reference for --jobs 2")
    args = ap.parse_args()

    bag, n_frames = ensure_bag(args.dir, args.seconds)
    if args.write_only:
        return
    size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
    ours_out, peer_out = args.dir / "ours-ds", args.dir / "peer-ds"
    ours_cmd = [args.bin, "-q", "convert", str(bag), "--out", str(ours_out), "--mapping", str(MAPPING)]
    peer_cmd = [sys.executable, str(HERE / "ros_multicam_peer.py"), str(bag), "--out", str(peer_out),
                "--mapping", str(MAPPING)]
    J1, J2, PEER = "snakefarm convert --jobs 1", "snakefarm convert --jobs 2", "peer (rosbags + Pillow + pyarrow)"
    runs = {J1: [], J2: []}
    pair = []
    if not args.no_peer:
        runs[PEER] = []
    for _ in range(args.reps):
        for name, jobs in ((J1, 1), (J2, 2)):
            wall, cpu, rss, out = timed(ours_cmd + ["--jobs", str(jobs)], ours_out)
            runs[name].append((wall, cpu, rss, json.loads(out)["frames"]))
        if not args.no_peer:
            wall, cpu, rss, out = timed(peer_cmd, peer_out)
            runs[PEER].append((wall, cpu, rss, int(out)))
        if args.pair:
            pair.append(timed_pair(ours_cmd + ["--jobs", "1"], [ours_out.with_name(f"pair-{i}") for i in (0, 1)]))
    med = {k: [statistics.median(r[i] for r in v) for i in range(4)] for k, v in runs.items()}
    peer = med.get(PEER)
    j1 = med[J1]
    print(f"bag {bag.name}: {size / 1e6:.1f} MB, {n_frames} frames per camera, {args.reps} rounds, "
          f"{os.cpu_count()} CPUs, loadavg {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("| what | rows | median s | CPU s | peak RSS MB | frames/s | MB/s | vs peer (wall) | vs peer (CPU) "
          "| vs --jobs 1 (wall) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, (wall, cpu, rss, rows) in med.items():
        vs_peer = f"{peer[0] / wall:.1f}× | {peer[1] / cpu:.1f}×" if peer else "– | –"
        print(f"| {name} | {rows:.0f} | {wall:.2f} | {cpu:.2f} | {rss:.0f} | {rows / wall:,.0f} "
              f"| {size / 1e6 / wall:.0f} | {vs_peer} | {j1[0] / wall:.2f}× |")
    if pair:
        w = statistics.median(pair)
        print(f"two `--jobs 1` at once: median {w:.2f} s for both; the machine's limit for two cores on this work: "
              f"{2 * j1[0] / w:.2f}× (`--jobs 2` reached {j1[0] / med[J2][0]:.2f}×); rounds: "
              + ", ".join(f"{x:.2f}" for x in pair))
    print("rounds (wall s, CPU s, peak RSS MB):")
    for name, v in runs.items():
        print(f"  {name}: " + "; ".join(f"{w:.2f}, {c:.2f}, {r:.0f}" for w, c, r, _ in v))


if __name__ == "__main__":
    main()
