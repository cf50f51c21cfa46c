#!/usr/bin/env python3
"""CPU per frame of `snakefarm generate --jobs 1` (user + system time of the child, from getrusage), the fixed
arena next to the randomised preset with one camera, with each group alone, without sensor noise, and with each
added camera, and the floor of them all, the preset's sensor noise alone: every variant run once per round, in an
order shuffled per round (so that a change of machine load hits all of them alike), with the previous run's files
written back in between; printed as a table of the median CPU per frame, the median of the per-round ratios to the
fixed arena of the same binary with their range, and the fastest round's (interference only adds time, so on a
noisy machine the fastest round is the steadiest figure).
CPU time, not wall time: the issue's target is CPU per frame, and on a shared machine wall time mostly measures
the other processes.

    python3 benches/randomise_cpu.py [--rounds 5] [--episodes 8] [--frames 150] [--only NAME,...] [BINARY ...]

BINARY defaults to target/debug/snakefarm (the dev profile is opt-level 3); several binaries (e.g. before and
after a change) are measured in the same rounds, each against its own fixed arena."""
import argparse
import os
import random
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

NO_NOISE = "[randomisation.appearance]\nnoise_std = [0.0, 0.0]\n"
# The fixed arena's look with the preset's sensor noise and nothing else drawn: what storing noisy frames costs
# (incompressible bytes written, CRC'd and hashed instead of compressed ones), a floor under the whole preset.
NOISE_ONLY = """[randomisation.appearance]
enabled = true
blur = [0.0, 0.0]
brightness = [0.0, 0.0]
colour_temperature_k = [6500.0, 6500.0]
contrast = [1.0, 1.0]
floor_rgb_jitter = 0
robot_rgb_jitter = 0
wall_rgb_jitter = 0
textures = ["plain"]
noise_std = [0.0, 4.0]
"""

VARIANTS = [
    ("fixed", []),
    ("randomised (preset, 1 camera)", ["--preset", "randomised"]),
    ("  without sensor noise", ["--preset", "randomised", "--config", "{no_noise}"]),
    ("  appearance only", ["--randomise", "appearance"]),
    ("  the preset's sensor noise only", ["--config", "{noise_only}"]),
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
    ap.add_argument("--only", default="", help="comma-separated substrings: measure only the variants whose "
                    "name holds one of them (the fixed arena always)")
    ap.add_argument("binaries", nargs="*", default=["target/debug/snakefarm"])
    args = ap.parse_args()
    wanted = [w for w in args.only.split(",") if w]
    variants = [(name, extra) for name, extra in VARIANTS
                if name == "fixed" or not wanted or any(w in name for w in wanted)]
    frames = args.episodes * args.frames
    scratch = Path(tempfile.mkdtemp(prefix="snakefarm-randomise-cpu-"))
    no_noise = scratch / "no-noise.toml"
    no_noise.write_text(NO_NOISE)
    noise_only = scratch / "noise-only.toml"
    noise_only.write_text(NOISE_ONLY)
    times = {(b, v): [] for b in args.binaries for v, _ in variants}
    try:
        for round_index in range(args.rounds):
            for binary in args.binaries:
                # A different order each round (seeded), and the previous run's output deleted and every dirty
                # page written back before the next starts: otherwise the kernel's work for one run's files
                # (the head camera's run writes 300 MB) is charged to whichever variant comes after it.
                for name, extra in random.Random(round_index).sample(variants, len(variants)):
                    out = scratch / "out"
                    shutil.rmtree(out, ignore_errors=True)
                    os.sync()
                    cmd = [binary, "generate", "--out", str(out), "--episodes", str(args.episodes),
                           "--frames-per-episode", str(args.frames), "--jobs", "1", "-q"]
                    cmd += [a.format(no_noise=no_noise, noise_only=noise_only) for a in extra]
                    times[(binary, name)].append(cpu_of(cmd))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    load = " ".join(open("/proc/loadavg").read().split()[:3]) if os.path.exists("/proc/loadavg") else "?"
    print(f"{args.episodes} × {args.frames} frames at 128×128, --jobs 1, median of {args.rounds} rounds, "
          f"{os.cpu_count()} cores, load {load}")
    for binary in args.binaries:
        base = statistics.median(times[(binary, "fixed")])
        print(f"\n{binary}\n")
        fastest_base = min(times[(binary, "fixed")])
        print("| variant | CPU µs/frame (median) | × fixed | per-round × fixed: median [min–max] | fastest round µs/frame "
              "| × fixed's fastest |")
        print("|---|---|---|---|---|---|")
        for name, _ in variants:
            m = statistics.median(times[(binary, name)])
            ratios = [t / f for t, f in zip(times[(binary, name)], times[(binary, "fixed")])]
            print(f"| {name} | {m / frames * 1e6:.0f} | {m / base:.2f} | {statistics.median(ratios):.2f} "
                  f"[{min(ratios):.2f}–{max(ratios):.2f}] | {min(times[(binary, name)]) / frames * 1e6:.0f} "
                  f"| {min(times[(binary, name)]) / fastest_base:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
