"""Scaling table of scale/ray_farm.py on this machine: the same run on Ray with 1 and 2 worker nodes (one CPU
each), and as one plain `generate --jobs J && convert --jobs J` process (J = 1, 2). Prints a Markdown table.

    sudo nice -n 10 target/scale-venv/bin/python tests/scale/bench_scaling.py --bin target/debug/snakefarm

Needs root (the Ray nodes run in a network namespace with only `lo`, as in the tests). Not a test: it asserts
nothing but that every run succeeded and that the datasets are identical.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
import conftest as c  # noqa: E402  (the fixtures' classes, used here without pytest)


def one_process(bin_path: str, root: Path, jobs: int, a) -> float:
    out = root / f"local-j{jobs}"
    out.mkdir()
    started = time.monotonic()
    gen = [bin_path, "-q", "generate", "--out", "mcap", "--episodes", a.episodes, "--frames-per-episode", a.frames,
           "--seed", 7, "--width", a.width, "--height", a.height, "--jobs", jobs]  # fmt: skip
    subprocess.run(list(map(str, gen)), cwd=out, check=True)
    conv = [bin_path, "-q", "convert", "mcap", "--out", "dataset", "--jobs", str(jobs)]
    subprocess.run(conv, cwd=out, check=True, stdout=subprocess.DEVNULL)
    return time.monotonic() - started


def ray_run(cluster, bin_path: str, root: Path, workers: int, a) -> tuple[float, float]:
    out = root / f"ray-w{workers}"
    args = ["--episodes", a.episodes, "--frames-per-episode", a.frames, "--shards", a.shards, "--seed", 7,
            "--out", out, "--width", a.width, "--height", a.height, "--bin", bin_path]  # fmt: skip
    started = time.monotonic()
    proc = cluster.farm(*map(str, args))
    stdout, stderr = proc.communicate(timeout=1800)
    seconds = time.monotonic() - started
    assert proc.returncode == 0, stderr[-3000:]
    busy = sum(json.loads(p.read_text())["seconds"] for p in (out / "_markers").glob("*.json"))
    return seconds, busy


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--bin", required=True)
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--frames", type=int, default=400)
    p.add_argument("--shards", type=int, default=8)
    p.add_argument("--width", type=int, default=64)
    p.add_argument("--height", type=int, default=64)
    a = p.parse_args()
    bin_path = str(Path(a.bin).resolve())
    root = Path(tempfile.mkdtemp(prefix="sfbench-"))
    rows = []
    for jobs in (1, 2):
        rows.append((f"one process, `--jobs {jobs}`", one_process(bin_path, root, jobs, a), None))
    ns = c.Netns(f"sfbench{int(time.time())}")
    subprocess.run(["ip", "netns", "add", ns.name], check=True)
    try:
        subprocess.run(ns.argv("ip", "link", "set", "lo", "up"), check=True)
        (root / "ray").mkdir()
        cluster = c.RayCluster(ns, root / "ray")
        cluster.start_head()
        for workers in (1, 2):
            cluster.add_worker()
            seconds, busy = ray_run(cluster, bin_path, root, workers, a)
            rows.append((f"Ray, {workers} worker node{'s' if workers > 1 else ''} × 1 CPU", seconds, busy))
    finally:
        ns.kill_all()
        subprocess.run(["ip", "netns", "del", ns.name], check=False)
    datasets = [root / "local-j1/dataset", root / "local-j2/dataset"]
    assert c.sha256_tree(datasets[0]) == c.sha256_tree(datasets[1])
    base = rows[1][1]
    frames = a.episodes * a.frames
    print(f"\n{a.episodes} episodes × {a.frames} frames at {a.width}×{a.height}, {a.shards} shards; {root}\n")
    print("| run | wall s | frames/s | ratio to one `--jobs 2` process | busy s in the binary |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, seconds, busy in rows:
        busy_s = f"{busy:.1f}" if busy is not None else "–"
        print(f"| {name} | {seconds:.1f} | {frames / seconds:.0f} | {seconds / base:.2f} | {busy_s} |")


if __name__ == "__main__":
    main()
