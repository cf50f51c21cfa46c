#!/usr/bin/env python3
"""`snakefarm convert` of a ROS 2 bag against a Python peer doing the same join, side by side in the same rounds.

    python benches/ros_convert_vs_peer.py [--dir DIR] [--seconds 30] [--bin target/release/snakefarm] [--reps 3]

Writes (once; kept in DIR and reused when its parameters match) a rosbag2 bag directory with `rosbags` (MCAP
storage, `metadata.yaml`): a 320×240 `rgb8` sensor_msgs/Image camera at 30 Hz (smooth moving patterns with
seeded noise, so PNG has something to compress), sensor_msgs/JointState (7 joints, names not in natural
order) and tf2_msgs/TFMessage (3 transforms, a gripper among them) at 100 Hz each, CDR little-endian,
`--seconds` long (30 s ≈ 210 MB). Then, in each round, in turn:

- `snakefarm convert BAG --image-topic /camera/image_raw --pose-topic /tf --pose-child-frame gripper
  --joint-states-topic /joint_states --joint-names joint_1,…,joint_6 --fps 30`: the whole LeRobot v3 dataset
  (PNG frames, Parquet, stats with quantiles, episodes, card, manifest), `--jobs` threads (default: all);
- the same with `--episode-seconds 5` (episodes of 150 frames: the Parquet writer holds one episode's row
  group at a time, so this is the memory of the pipeline itself);
- `benches/ros_convert_peer.py` on the same bag: `mcap-ros2-support` decoding, the same as-of join, Pillow PNG
  (`compress_level=1`), one Parquet file with pyarrow (no stats, no metadata: less work than ours).

Each run is a child process timed from start to exit; its CPU time (user + system) and peak RSS come from
`os.wait4`. The table gives the medians over the rounds, frames/s, MB/s of bag, and the ratios to the peer
(wall and CPU: on a loaded machine wall time mostly measures the wait for a core). Run it with a venv that has
`rosbags`, `mcap-ros2-support`, `pyarrow`, Pillow and PyYAML (`tests/python/requirements.txt`).
"""
import argparse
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
JOINTS_IN_MESSAGE = ["joint_4", "joint_2", "joint_7", "joint_1", "joint_6", "joint_3", "joint_5"]
JOINT_NAMES = [f"joint_{j}" for j in range(1, 7)]
W, H = 320, 240


def frames(n: int):
    """`n` distinct 320×240 RGB frames: a moving gradient and rings, plus seeded noise (±6)."""
    rng = np.random.default_rng(19)
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    out = []
    for k in range(n):
        r = np.hypot(x - W / 2 - 40 * math.cos(k / 5), y - H / 2 - 30 * math.sin(k / 5))
        base = np.stack([(x + 3 * k) % 256, (y * 1.5 + 5 * k) % 256, 128 + 100 * np.sin(r / 9)], axis=-1)
        noise = rng.integers(-6, 7, size=base.shape)
        out.append(np.clip(base + noise, 0, 255).astype(np.uint8).reshape(-1))
    return out


def write_bag(bag: Path, seconds: float) -> int:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    t0 = 1_700_000_000 * 10**9
    images = frames(30)
    rng = np.random.default_rng(7)
    events = [(t0 + round(i * 1e9 / 30), 0, "camera") for i in range(int(seconds * 30))]
    for i in range(int(seconds * 100)):
        t = t0 + i * 10_000_000
        events += [(t + 1_000_000, 1, "joints"), (t + 2_000_000, 2, "tf")]
    events.sort()
    image_t, joints_t, tf_t = "sensor_msgs/msg/Image", "sensor_msgs/msg/JointState", "tf2_msgs/msg/TFMessage"

    def header(t_ns, lag_ns, frame):
        s = t_ns - lag_ns
        return Header(stamp=Time(sec=s // 10**9, nanosec=s % 10**9), frame_id=frame)

    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        cam = w.add_connection("/camera/image_raw", image_t, typestore=ts)
        joints = w.add_connection("/joint_states", joints_t, typestore=ts)
        tf = w.add_connection("/tf", tf_t, typestore=ts)
        for n, (t_ns, _, kind) in enumerate(events):
            if kind == "camera":
                msg = T[image_t](header=header(t_ns, 30_000_000, "camera"), height=H, width=W, encoding="rgb8",
                                 is_bigendian=0, step=W * 3, data=images[n % len(images)])
                w.write(cam, t_ns, ts.serialize_cdr(msg, image_t))
            elif kind == "joints":
                q = rng.normal(size=7)
                msg = T[joints_t](header=header(t_ns, 1_000_000, ""), name=JOINTS_IN_MESSAGE, position=q,
                                  velocity=q * 0.5, effort=q * 0.1)
                w.write(joints, t_ns, ts.serialize_cdr(msg, joints_t))
            else:
                a = (t_ns - t0) * 1e-9
                transforms = [
                    T["geometry_msgs/msg/TransformStamped"](
                        header=header(t_ns, 1_000_000, parent), child_frame_id=child,
                        transform=T["geometry_msgs/msg/Transform"](
                            translation=V3(x=math.cos(a + k), y=math.sin(a + k), z=0.1 * k),
                            rotation=Q(x=0.0, y=0.0, z=math.sin((a + k) / 2), w=math.cos((a + k) / 2))))
                    for k, (parent, child) in enumerate([("base", "link_0"), ("link_0", "link_1"),
                                                         ("link_1", "gripper")])
                ]
                w.write(tf, t_ns, ts.serialize_cdr(T[tf_t](transforms=transforms), tf_t))
    return sum(1 for e in events if e[2] == "camera")


def timed(cmd, out: Path):
    """Runs `cmd` (writing `out`, removed first): wall seconds, CPU seconds, peak RSS in MB, stdout."""
    if out.exists():
        shutil.rmtree(out)
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    # wait4 gives this child's own rusage (RUSAGE_CHILDREN would mix every child waited for).
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t
    stdout, stderr = proc.stdout.read(), proc.stderr.read()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode not in (0, 3):
        raise SystemExit(f"{' '.join(map(str, cmd))} exited {proc.returncode}:\n{stderr.decode()}")
    return wall, ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024, stdout


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "snakefarm-ros-convert-bench")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--bin", default="target/release/snakefarm")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=0, help="snakefarm --jobs (0: all CPUs)")
    args = ap.parse_args()

    bag = args.dir / f"bag-{args.seconds:g}s"
    stamp = args.dir / f"bag-{args.seconds:g}s.json"
    if not stamp.is_file():
        if bag.exists():
            shutil.rmtree(bag)
        args.dir.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        frames_written = write_bag(bag, args.seconds)
        stamp.write_text(json.dumps({"frames": frames_written}))
        print(f"wrote {bag} in {time.perf_counter() - t:.1f} s")
    n_frames = json.loads(stamp.read_text())["frames"]
    size = sum(p.stat().st_size for p in bag.glob("*.mcap"))

    ours_out, peer_out = args.dir / "ours-ds", args.dir / "peer-ds"
    ours_cmd = [args.bin, "-q", "convert", str(bag), "--out", str(ours_out), "--fps", "30",
                "--image-topic", "/camera/image_raw", "--pose-topic", "/tf", "--pose-child-frame", "gripper",
                "--joint-states-topic", "/joint_states", "--joint-names", ",".join(JOINT_NAMES)]
    if args.jobs:
        ours_cmd += ["--jobs", str(args.jobs)]
    peer_cmd = [sys.executable, str(HERE / "ros_convert_peer.py"), str(bag), "--out", str(peer_out),
                "--fps", "30", "--image-topic", "/camera/image_raw", "--pose-topic", "/tf",
                "--child-frame", "gripper", "--joints-topic", "/joint_states",
                "--joint-names", ",".join(JOINT_NAMES)]
    ours = {"snakefarm convert": ours_cmd, "snakefarm convert --episode-seconds 5": ours_cmd + ["--episode-seconds", "5"]}
    runs = {name: [] for name in ours}
    runs["peer (mcap-ros2-support + Pillow + pyarrow)"] = []
    for _ in range(args.reps):
        for name, cmd in ours.items():
            wall, cpu, rss, out = timed(cmd, ours_out)
            runs[name].append((wall, cpu, rss, json.loads(out)["frames"]))
        wall, cpu, rss, out = timed(peer_cmd, peer_out)
        runs["peer (mcap-ros2-support + Pillow + pyarrow)"].append((wall, cpu, rss, int(out)))

    med = {k: [statistics.median(r[i] for r in v) for i in range(4)] for k, v in runs.items()}
    peer = med["peer (mcap-ros2-support + Pillow + pyarrow)"]
    print(f"bag {bag.name}: {size / 1e6:.1f} MB, {n_frames} camera frames, {args.reps} rounds, "
          f"{os.cpu_count()} CPUs, loadavg {os.getloadavg()[0]:.2f}")
    print("| what | rows | median s | frames/s | MB/s | CPU s | peak RSS MB | vs peer (wall) | vs peer (CPU) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, (wall, cpu, rss, rows) in med.items():
        print(f"| {name} | {rows:.0f} | {wall:.2f} | {n_frames / wall:,.0f} | {size / 1e6 / wall:.0f} | {cpu:.2f} "
              f"| {rss:.0f} | {peer[0] / wall:.1f}× | {peer[1] / cpu:.1f}× |")


if __name__ == "__main__":
    main()
