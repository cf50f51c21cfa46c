#!/usr/bin/env python3
"""Peak memory of `snakefarm convert` against the recording's length: it must not grow with it (issue 20,
"peak memory ≤ 500 MB whatever the recording's size").

    python benches/convert_memory.py [--dir DIR] [--seconds 30,120] [--bin target/debug/snakefarm] [--reps 1]

For each length, writes (once, kept in DIR) two rosbag2 recordings: the one-camera bag of
`benches/ros_convert_vs_peer.py` (320×240 rgb8 at 30 Hz, joint states and TF at 100 Hz; 30 s ≈ 210 MB) and the
multi-camera one of `benches/ros_multicam_vs_peer.py` (three cameras at 30 Hz, two of them rgb8, joint states
and a leader arm at 200 Hz; 30 s ≈ 430 MB). Each is one episode (no `--episode-seconds`, no gap), the case
whose memory grew with the length while an episode was one Parquet row group. Then converts each, a whole
process per run, with the snake converter's topic flags (one camera) or `--mapping benches/ros_multicam.toml`
(three), at `--jobs 1` and `--jobs 2`, and prints peak RSS (`os.wait4`), wall and CPU seconds (medians over
`--reps`).
"""
import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import ros_convert_vs_peer as one_camera  # noqa: E402
import ros_multicam_vs_peer as multicam  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", type=Path, default=Path(tempfile.gettempdir()) / "snakefarm-memory-bench")
    ap.add_argument("--seconds", default="30,120")
    ap.add_argument("--bin", default="target/debug/snakefarm")
    ap.add_argument("--reps", type=int, default=1)
    args = ap.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    out = args.dir / "ds"
    rows = []
    for seconds in [float(s) for s in args.seconds.split(",")]:
        bag1 = args.dir / f"bag-{seconds:g}s"
        if not (args.dir / f"bag-{seconds:g}s.done").is_file():
            one_camera.write_bag(bag1, seconds)
            (args.dir / f"bag-{seconds:g}s.done").write_text("")
        bag3, _ = multicam.ensure_bag(args.dir, seconds)
        one_cmd = [args.bin, "-q", "convert", str(bag1), "--out", str(out), "--fps", "30",
                   "--image-topic", "/camera/image_raw", "--pose-topic", "/tf", "--pose-child-frame", "gripper",
                   "--joint-states-topic", "/joint_states", "--joint-names",
                   ",".join(one_camera.JOINT_NAMES)]
        three_cmd = [args.bin, "-q", "convert", str(bag3), "--out", str(out), "--mapping", str(multicam.MAPPING)]
        for what, bag, cmd in (("one camera, topic flags", bag1, one_cmd), ("three cameras, --mapping", bag3, three_cmd)):
            size = sum(p.stat().st_size for p in bag.glob("*.mcap"))
            for jobs in (1, 2):
                runs = [one_camera.timed(cmd + ["--jobs", str(jobs)], out) for _ in range(args.reps)]
                wall, cpu, rss = (statistics.median(r[i] for r in runs) for i in range(3))
                rows.append((what, f"{seconds:g} s", size, jobs, wall, cpu, rss))
                print(rows[-1], flush=True)
    if out.exists():
        import shutil
        shutil.rmtree(out)
    print(f"{os.cpu_count()} CPUs, loadavg {' '.join(f'{x:.2f}' for x in os.getloadavg())}, {args.reps} rounds")
    print("| recording | length | MB | --jobs | wall s | CPU s | peak RSS MB |")
    print("|---|---|---|---|---|---|---|")
    for what, length, size, jobs, wall, cpu, rss in rows:
        print(f"| {what} | {length} | {size / 1e6:.0f} | {jobs} | {wall:.2f} | {cpu:.2f} | {rss:.0f} |")


if __name__ == "__main__":
    main()
