"""`snakefarm convert --jobs 1` against `--jobs 2` as whole processes, alternating, N rounds.

    python3 benches/convert_jobs.py NAME ROUNDS INPUT.mcap... [convert flags...]
    python3 benches/convert_jobs.py peer-20k 21 peer-default-20k.mcap --image-topic /camera \\
        --pose-topic /snake/head --episode-seconds 50

Wall time by `time.perf_counter` around each process (`/usr/bin/time`'s 10 ms steps are too coarse for runs of
a tenth of a second). Prints the two medians, the ratio of the medians and the median (and range) of the
per-round ratios: on a shared box the rounds drift together, so the per-round ratio is the steadier figure. Also
the fastest run of each (interference from other tenants only adds time, so the minimum is the run least
disturbed) and their ratio.
Env: SNAKEFARM_BIN (default target/release/snakefarm), WORK (scratch for the outputs, default a temp dir).
"""
import os
import shutil
import statistics as st
import subprocess
import sys
import tempfile
import time

BIN = os.environ.get("SNAKEFARM_BIN", "target/release/snakefarm")


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    name, rounds, args = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    work = os.environ.get("WORK") or tempfile.mkdtemp(prefix="snakefarm-convert-jobs-")
    times = {1: [], 2: []}
    for _ in range(rounds):
        for jobs in (1, 2):
            out = os.path.join(work, f"out-{jobs}")
            shutil.rmtree(out, ignore_errors=True)
            start = time.perf_counter()
            subprocess.run([BIN, "-q", "convert", *args, "--out", out, "--jobs", str(jobs)], check=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            times[jobs].append(time.perf_counter() - start)
            shutil.rmtree(out, ignore_errors=True)
    m1, m2 = st.median(times[1]), st.median(times[2])
    ratios = [a / b for a, b in zip(times[1], times[2])]
    print(f"{name}: --jobs 1 {m1 * 1000:.0f} ms, --jobs 2 {m2 * 1000:.0f} ms, ratio of medians {m1 / m2:.2f}, "
          f"median per-round ratio {st.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}], "
          f"fastest {min(times[1]) * 1000:.0f} / {min(times[2]) * 1000:.0f} ms (ratio {min(times[1]) / min(times[2]):.2f}), "
          f"n={rounds}")


if __name__ == "__main__":
    main()
