#!/usr/bin/env python3
"""`snakefarm cat` on a ROS 2 bag against the Python ROS decoders, side by side in the same rounds.

    python benches/ros_cat_vs_peer.py [--dir DIR] [--seconds 30] [--bin target/release/snakefarm] [--reps 5]
                                      [--baseline OLD_BIN]

Writes (once; kept in DIR and reused when its parameters match) a rosbag2 MCAP bag with `rosbags`: a 320×240
`rgb8` camera at 30 Hz, `sensor_msgs/JointState` (7 joints) and `tf2_msgs/TFMessage` (2 transforms) at 100 Hz
each, CDR little-endian, `--seconds` long (30 s ≈ 210 MB); `--camera-hz 0` leaves the camera out. Then, in each round, in turn:

- `snakefarm cat BAG.mcap > /dev/null`: the whole process (start-up, reading, decoding every message to
  NDJSON with images base64-encoded, writing it); and the same with `--no-mmap` (the file read with pread
  into buffers instead of through a memory map);
- `mcap-ros2-support`: `iter_decoded_messages` over the same file in file order (decoding only, no output);
- `rosbags`: `AnyReader.messages()` + `deserialize` of every message (decoding only, no output).

- the floor: `dd` reads the file into a user buffer and throws it away (no decoding, no output), what any
  reader pays for the bytes at least.

The table gives the median over the rounds and messages/s, and the median CPU time (user + system, all
threads): on a loaded machine wall time mostly measures the wait for a core, CPU time what each one costs.
The peers do less work than we do (no JSON).
Run it with a venv that has `mcap-ros2-support` and `rosbags` (`tests/python/requirements.txt`).
"""
import argparse
import json
import math
import os
import resource
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np


def write_bag(bag: Path, seconds: float, camera_hz: float = 30.0):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, 320 * 240 * 3, dtype=np.uint8) for _ in range(8)]
    names = [f"joint_{i}" for i in range(7)]
    events = []
    for i in range(int(seconds * camera_hz)):
        events.append((round(i * 1e9 / camera_hz), "camera"))
    for i in range(int(seconds * 100)):
        t = round(i * 1e7)
        events += [(t, "joints"), (t + 1, "tf")]
    events.sort()
    image_t, joints_t, tf_t = "sensor_msgs/msg/Image", "sensor_msgs/msg/JointState", "tf2_msgs/msg/TFMessage"
    with Writer(bag, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        cam = w.add_connection("/camera/image_raw", image_t, typestore=ts)
        joints = w.add_connection("/joint_states", joints_t, typestore=ts)
        tf = w.add_connection("/tf", tf_t, typestore=ts)
        for n, (t_ns, kind) in enumerate(events):
            header = Header(stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="base")
            if kind == "camera":
                msg = T[image_t](header=header, height=240, width=320, encoding="rgb8", is_bigendian=0,
                                 step=960, data=frames[n % len(frames)])
                w.write(cam, t_ns, ts.serialize_cdr(msg, image_t))
            elif kind == "joints":
                q = rng.normal(size=7)
                msg = T[joints_t](header=header, name=names, position=q, velocity=q * 0.5, effort=q * 0.1)
                w.write(joints, t_ns, ts.serialize_cdr(msg, joints_t))
            else:
                a = t_ns * 1e-9
                transforms = [
                    T["geometry_msgs/msg/TransformStamped"](
                        header=header, child_frame_id=f"link_{k}",
                        transform=T["geometry_msgs/msg/Transform"](
                            translation=V3(x=math.cos(a), y=math.sin(a), z=0.1 * k),
                            rotation=Q(x=0.0, y=0.0, z=math.sin(a / 2), w=math.cos(a / 2))))
                    for k in range(2)
                ]
                w.write(tf, t_ns, ts.serialize_cdr(T[tf_t](transforms=transforms), tf_t))
    return len(events)


def mcap_ros2_support(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    n = 0
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _ in reader.iter_decoded_messages(log_time_order=False):
            n += 1
    return n


def rosbags_deserialize(bag):
    from rosbags.highlevel import AnyReader

    n = 0
    with AnyReader([bag]) as reader:
        for conn, _t, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            n += 1
    return n


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "snakefarm-ros-bench")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--bin", default="target/release/snakefarm")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--baseline", metavar="BIN",
                    help="another snakefarm binary (an older build) whose `cat` gets a row of its own, in the "
                         "same rounds: what a change to the reader buys")
    ap.add_argument("--camera-hz", type=float, default=30.0,
                    help="camera rate; 0 writes a bag of joint states and TF only, where decoding, not the "
                         "image bytes, is the work")
    args = ap.parse_args()

    bag = args.dir / (f"bag-{args.seconds:g}s" + ("" if args.camera_hz == 30 else f"-cam{args.camera_hz:g}"))
    stamp = bag / "bench.json"
    if not stamp.is_file():
        if bag.exists():
            subprocess.run(["rm", "-rf", str(bag)], check=True)
        args.dir.mkdir(parents=True, exist_ok=True)
        t = time.perf_counter()
        messages = write_bag(bag, args.seconds, args.camera_hz)
        stamp.write_text(json.dumps({"messages": messages}))
        print(f"wrote {bag} in {time.perf_counter() - t:.1f} s")
    messages = json.loads(stamp.read_text())["messages"]
    (mcap,) = sorted(bag.glob("*.mcap"))
    size = os.path.getsize(mcap)

    def ours(*flags, binary=args.bin):
        subprocess.run([binary, "-q", "cat", *flags, str(mcap)], stdout=subprocess.DEVNULL, check=True)
        return messages

    def read_floor():
        # The machine's floor for any reader of the file: the kernel copying it into a user buffer, one thread
        # (`dd`: read(2) of 1 MiB blocks, written to /dev/null, which costs nothing).
        subprocess.run(["dd", f"if={mcap}", "of=/dev/null", "bs=1M"], stderr=subprocess.DEVNULL, check=True)
        return messages

    contenders = {
        "snakefarm cat (NDJSON to /dev/null)": ours,
        "snakefarm cat --no-mmap (read(2) instead of the memory map)": lambda: ours("--no-mmap"),
        **({f"baseline: {args.baseline} cat": lambda: ours(binary=args.baseline)} if args.baseline else {}),
        "mcap-ros2-support iter_decoded_messages": lambda: mcap_ros2_support(mcap),
        "rosbags AnyReader + deserialize": lambda: rosbags_deserialize(bag),
        "floor: dd bs=1M of the file to /dev/null (reading only)": read_floor,
    }
    times = {name: [] for name in contenders}
    cpu = {name: [] for name in contenders}

    def cpu_s():
        # This process (the Python peers) and its waited-for children (snakefarm), user + system.
        own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

    for _ in range(args.reps):
        for name, run in contenders.items():
            c, t = cpu_s(), time.perf_counter()
            assert run() == messages, name
            times[name].append(time.perf_counter() - t)
            cpu[name].append(cpu_s() - c)

    ours_med = statistics.median(times["snakefarm cat (NDJSON to /dev/null)"])
    ours_cpu = statistics.median(cpu["snakefarm cat (NDJSON to /dev/null)"])
    print(f"bag {mcap.name}: {size / 1e6:.1f} MB, {messages} messages, {args.reps} rounds, "
          f"loadavg {os.getloadavg()[0]:.2f}")
    print("| what | median s | min s | messages/s | snakefarm cat is | median CPU s | by CPU time |")
    print("|---|---|---|---|---|---|---|")
    for name, ts in times.items():
        med, c = statistics.median(ts), statistics.median(cpu[name])
        print(f"| {name} | {med:.3f} | {min(ts):.3f} | {messages / med:,.0f} | {med / ours_med:.1f}× faster "
              f"| {c:.3f} | {c / ours_cpu:.1f}× |")


if __name__ == "__main__":
    main()
