"""Two or more snakefarm binaries on the same command, as whole processes, alternating, N rounds.

    SNAKEFARM_BINS="before=/tmp/sf-old after=target/release/snakefarm" \\
        python3 benches/ab.py 9 generate --out {out} --episodes 8 --frames-per-episode 600 --jobs 1 -q

`{out}` in the arguments is replaced by a fresh scratch path for every run (removed after it). Each round runs
every binary once, the order rotating from round to round, so that the load of a shared box falls on all of
them alike. For each binary: the median wall time (`time.perf_counter` around the process) and the median CPU
time (user + sys of the child, from `os.wait4`), then each binary's per-round wall and CPU ratios to the first
one (medians, and the CPU ratio's range): on a shared machine CPU time is steadier than wall time, and the rounds drift together, so the
per-round ratio is the figure to quote. Env: SNAKEFARM_BINS (space-separated NAME=PATH, at least one), WORK
(scratch parent, default a temp dir).
"""
import os
import shutil
import statistics as st
import subprocess
import sys
import tempfile
import time


def binaries():
    spec = os.environ.get("SNAKEFARM_BINS", "")
    out = {}
    for item in spec.split():
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            sys.exit(f"SNAKEFARM_BINS: {item!r} is not NAME=PATH")
        out[name] = path
    if not out:
        sys.exit("set SNAKEFARM_BINS to NAME=PATH pairs, e.g. SNAKEFARM_BINS=\"a=target/release/snakefarm\"")
    return out


def run_once(binary, args, work):
    out = os.path.join(work, "out")
    argv = [binary] + [a.replace("{out}", out) for a in args]
    start = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    code = os.waitstatus_to_exitcode(status)
    if code not in (0, 3):
        sys.exit(f"{' '.join(argv)} exited {code}:\n{err}")
    shutil.rmtree(out, ignore_errors=True)
    if os.path.isfile(out):
        os.remove(out)
    return wall, usage.ru_utime + usage.ru_stime


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    rounds, args = int(sys.argv[1]), sys.argv[2:]
    bins = binaries()
    names = list(bins)
    work = os.environ.get("WORK") or tempfile.mkdtemp(prefix="snakefarm-ab-")
    wall = {n: [] for n in names}
    cpu = {n: [] for n in names}
    for r in range(rounds):
        order = names[r % len(names):] + names[:r % len(names)]
        for n in order:
            w, c = run_once(bins[n], args, work)
            wall[n].append(w)
            cpu[n].append(c)
    load = open("/proc/loadavg").read().split()[:3]
    print(f"{rounds} rounds of `snakefarm {' '.join(args)}`, load {' '.join(load)}")
    print(f"| binary | wall s (median) | CPU s (median) | per-round wall ratio to {names[0]} | "
          f"per-round CPU ratio to {names[0]} (median [min–max]) |")
    print("|---|---|---|---|---|")
    for n in names:
        ratios = [c / b for c, b in zip(cpu[n], cpu[names[0]])]
        wall_ratios = [w / b for w, b in zip(wall[n], wall[names[0]])]
        print(f"| {n} | {st.median(wall[n]):.3f} | {st.median(cpu[n]):.3f} | {st.median(wall_ratios):.3f} | "
              f"{st.median(ratios):.3f} [{min(ratios):.3f}–{max(ratios):.3f}] |")


if __name__ == "__main__":
    main()
