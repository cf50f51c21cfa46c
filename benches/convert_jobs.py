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
With PAIR=1, each round also runs a share-nothing reference for two threads: two `--jobs 1` processes at once,
one on each half of the input files (nothing shared between them but the machine). `--jobs 1` over that pair's
wall time is what two cores give this work here and now; the pair over `--jobs 2` is how much of it `--jobs 2`
gets (1.00 = all of it).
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
    pair = os.environ.get("PAIR", "0") not in ("", "0")
    inputs = [a for a in args if a.endswith(".mcap")]
    flags = [a for a in args if not a.endswith(".mcap")]
    if pair and len(inputs) < 2:
        sys.exit("PAIR=1 needs two input files or more (one half for each process)")
    halves = (inputs[: len(inputs) // 2], inputs[len(inputs) // 2:])
    work = os.environ.get("WORK") or tempfile.mkdtemp(prefix="snakefarm-convert-jobs-")
    out = os.path.join(work, "out")
    times = {(label, jobs): [] for label in bins for jobs in (1, 2, "pair")}
    for _ in range(rounds):
        for label, binary in bins.items():
            for jobs in (1, 2):
                shutil.rmtree(out, ignore_errors=True)
                start = time.perf_counter()
                subprocess.run([binary, "-q", "convert", *args, "--out", out, "--jobs", str(jobs)], check=True,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                times[(label, jobs)].append(time.perf_counter() - start)
                shutil.rmtree(out, ignore_errors=True)
            if pair:
                outs = [f"{out}-{h}" for h in (0, 1)]
                start = time.perf_counter()
                procs = [subprocess.Popen([binary, "-q", "convert", *half, *flags, "--out", o, "--jobs", "1"],
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                         for half, o in zip(halves, outs)]
                if any(p.wait() != 0 for p in procs):
                    sys.exit(f"{binary}: a --jobs 1 run on half of the inputs failed")
                times[(label, "pair")].append(time.perf_counter() - start)
                for o in outs:
                    shutil.rmtree(o, ignore_errors=True)
    for label in bins:
        t1, t2 = times[(label, 1)], times[(label, 2)]
        m1, m2 = st.median(t1), st.median(t2)
        ratios = [a / b for a, b in zip(t1, t2)]
        tag = f"{name} [{label}]" if label else name
        print(f"{tag}: --jobs 1 {m1 * 1000:.0f} ms, --jobs 2 {m2 * 1000:.0f} ms, ratio of medians {m1 / m2:.2f}, "
              f"median per-round ratio {st.median(ratios):.2f} [{min(ratios):.2f}-{max(ratios):.2f}], "
              f"fastest {min(t1) * 1000:.0f} / {min(t2) * 1000:.0f} ms (ratio {min(t1) / min(t2):.2f}), "
              f"n={rounds}")
        if pair:
            tp = times[(label, "pair")]
            mp = st.median(tp)
            print(f"{tag}: two --jobs 1 processes on the halves at once {mp * 1000:.0f} ms: what the machine gives, "
                  f"--jobs 1 / pair {m1 / mp:.2f} (per round {st.median(a / b for a, b in zip(t1, tp)):.2f}), "
                  f"--jobs 2 gets pair / --jobs 2 {mp / m2:.2f} of it "
                  f"(per round {st.median(a / b for a, b in zip(tp, t2)):.2f})")


if __name__ == "__main__":
    main()
