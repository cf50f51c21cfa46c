"""`snakefarm convert --jobs 1` against `--jobs 2` as whole processes, alternating, N rounds.

    python3 benches/convert_jobs.py NAME ROUNDS INPUT.mcap... [convert flags...]
    python3 benches/convert_jobs.py peer-20k 21 peer-default-20k.mcap --image-topic /camera \\
        --pose-topic /snake/head --episode-seconds 50
    SNAKEFARM_BINS="before=/tmp/sf-old after=target/release/snakefarm" python3 benches/convert_jobs.py ...

Wall time by `time.perf_counter` around each process (`/usr/bin/time`'s 10 ms steps are too coarse for runs of
a tenth of a second). Prints the two medians, the ratio of the medians and the median (and range) of the
per-round ratios: on a shared box the rounds drift together, so the per-round ratio is the steadier figure. Also
the fastest run of each (interference from other tenants only adds time, so the minimum is the run least
disturbed) and their ratio.
Env: SNAKEFARM_BIN (default target/release/snakefarm); SNAKEFARM_BINS (space-separated NAME=PATH: compare
binaries, each round running every one of them with --jobs 1 and 2, one line each); WORK (scratch for the
outputs, default a temp dir; each output is removed after its run).
"""
import os
import shutil
import statistics as st
import subprocess
import sys
import tempfile
import time


def binaries() -> dict[str, str]:
    spec = os.environ.get("SNAKEFARM_BINS")
    if not spec:
        return {"": os.environ.get("SNAKEFARM_BIN", "target/release/snakefarm")}
    out = {}
    for item in spec.split():
        label, sep, path = item.partition("=")
        if not sep or not label or not path:
            sys.exit(f"SNAKEFARM_BINS: {item!r} is not NAME=PATH")
        out[label] = path
    return out


def main() -> None:
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    name, rounds, args = sys.argv[1], int(sys.argv[2]), sys.argv[3:]
    bins = binaries()
    work = os.environ.get("WORK") or tempfile.mkdtemp(prefix="snakefarm-convert-jobs-")
    out = os.path.join(work, "out")
    times = {(label, jobs): [] for label in bins for jobs in (1, 2)}
    for _ in range(rounds):
        for label, binary in bins.items():
            for jobs in (1, 2):
                shutil.rmtree(out, ignore_errors=True)
                start = time.perf_counter()
                subprocess.run([binary, "-q", "convert", *args, "--out", out, "--jobs", str(jobs)], check=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                times[(label, jobs)].append(time.perf_counter() - start)
                shutil.rmtree(out, ignore_errors=True)
    for label in bins:
        t1, t2 = times[(label, 1)], times[(label, 2)]
        m1, m2 = st.median(t1), st.median(t2)
        ratios = [a / b for a, b in zip(t1, t2)]
        tag = f"{name} [{label}]" if label else name
        print(f"{tag}: --jobs 1 {m1 * 1000:.0f} ms, --jobs 2 {m2 * 1000:.0f} ms, ratio of medians {m1 / m2:.2f}, "
              f"median per-round ratio {st.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}], "
              f"fastest {min(t1) * 1000:.0f} / {min(t2) * 1000:.0f} ms (ratio {min(t1) / min(t2):.2f}), "
              f"n={rounds}")


if __name__ == "__main__":
    main()
