#!/usr/bin/env python3
"""CPU per frame of `snakefarm generate --jobs 1` (user + system time of the child, from getrusage), the fixed
arena next to the randomised preset with one camera, with each group alone, without sensor noise, and with each
added camera: every variant run once per round, rounds interleaved (so that a change of machine load hits all of
them alike), the median of the rounds printed as a table with the ratio to the fixed arena of the same binary.
CPU time, not wall time: the issue's target is CPU per frame, and on a shared machine wall time mostly measures
the other processes.

    python3 benches/randomise_cpu.py [--rounds 5] [--episodes 8] [--frames 150] [BINARY ...]

BINARY defaults to target/debug/snakefarm (the dev profile is opt-level 3); several binaries (e.g. before and
after a change) are measured in the same rounds, each against its own fixed arena."""
import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

NO_NOISE = "[randomisation.appearance]\nnoise_std = [0.0, 0.0]\n"

VARIANTS = [
    ("fixed", []),
    ("randomised (preset, 1 camera)", ["--preset", "randomised"]),
    ("  without sensor noise", ["--preset", "randomised", "--config", "{no_noise}"]),
    ("  appearance only", ["--randomise", "appearance"]),
    ("  camera only", ["--randomise", "camera"]),
    ("  scene only", ["--randomise", "scene"]),
    ("  physics only", ["--randomise", "physics"]),
    ("randomised + oblique", ["--preset", "randomised", "--cameras", "overhead,oblique"]),
    ("randomised + head", ["--preset", "randomised", "--cameras", "overhead,head"]),
]


def cpu_of(cmd):
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("binaries", nargs="*", default=["target/debug/snakefarm"])
    args = ap.parse_args()
    frames = args.episodes * args.frames
    scratch = Path(tempfile.mkdtemp(prefix="snakefarm-randomise-cpu-"))
    no_noise = scratch / "no-noise.toml"
    no_noise.write_text(NO_NOISE)
    times = {(b, v): [] for b in args.binaries for v, _ in VARIANTS}
    try:
        for _ in range(args.rounds):
            for binary in args.binaries:
                for name, extra in VARIANTS:
                    out = scratch / "out"
                    shutil.rmtree(out, ignore_errors=True)
                    cmd = [binary, "generate", "--out", str(out), "--episodes", str(args.episodes),
                           "--frames-per-episode", str(args.frames), "--jobs", "1", "-q"]
                    cmd += [a.format(no_noise=no_noise) for a in extra]
                    times[(binary, name)].append(cpu_of(cmd))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    load = " ".join(open("/proc/loadavg").read().split()[:3]) if os.path.exists("/proc/loadavg") else "?"
    print(f"{args.episodes} × {args.frames} frames at 128×128, --jobs 1, median of {args.rounds} rounds, "
          f"{os.cpu_count()} cores, load {load}")
    for binary in args.binaries:
        base = statistics.median(times[(binary, "fixed")])
        print(f"\n{binary}\n")
        print("| variant | CPU µs/frame (median) | × fixed |")
        print("|---|---|---|")
        for name, _ in VARIANTS:
            m = statistics.median(times[(binary, name)])
            print(f"| {name} | {m / frames * 1e6:.0f} | {m / base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
