#!/usr/bin/env python3
"""`snakefarm cat` / `inspect --scan` / `doctor` against the Python `mcap` reader, on one file, in one run.

    python benches/cat_vs_peer.py FILE.mcap [--bin target/release/snakefarm] [--reps 7]

Run it with the peer's venv (`$SNAKEFARM_PEERS_DIR/setup.sh` makes it; the peers are the project's shared/peers folder), e.g.
`~/.cache/snakefarm-peers/venv/bin/python benches/cat_vs_peer.py /tmp/benchkeep/bench-10MB.mcap`.
The file of `cargo bench --bench inspect` is kept with `SNAKEFARM_BENCH_KEEP_DIR=DIR`.

Each round runs every contender once, in turn, so that the load of a shared box falls on all of them alike;
the table gives the median over the rounds, and the ratio of medians against the peer. Our verbs are timed as
whole processes (start-up and writing the NDJSON to /dev/null included); the peer is `raw_floor.py`'s
`iter-file` (SeekingReader.iter_messages in file order, no decoding) timed inside this process, so the
comparison is conservative for us: the peer neither starts a process nor decodes a message.
"""
import argparse
import os
import statistics
import subprocess
import time

from mcap.reader import make_reader


def peer_iter_file(path):
    n = 0
    with open(path, "rb") as fh:
        for _s, _c, _m in make_reader(fh).iter_messages(log_time_order=False):
            n += 1
    return n


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mcap")
    ap.add_argument("--bin", default="target/release/snakefarm")
    ap.add_argument("--reps", type=int, default=7)
    args = ap.parse_args()

    messages = peer_iter_file(args.mcap)
    ours = {
        "cat --format ndjson": [args.bin, "-q", "cat", args.mcap, "--format", "ndjson"],
        "inspect --scan": [args.bin, "-q", "inspect", "--scan", args.mcap],
        "doctor": [args.bin, "-q", "doctor", args.mcap],
    }
    times = {name: [] for name in ["python mcap iter-file", *ours]}
    for _ in range(args.reps):
        t = time.perf_counter()
        assert peer_iter_file(args.mcap) == messages
        times["python mcap iter-file"].append(time.perf_counter() - t)
        for name, cmd in ours.items():
            t = time.perf_counter()
            subprocess.run(cmd, stdout=subprocess.DEVNULL, check=True)
            times[name].append(time.perf_counter() - t)

    size = os.path.getsize(args.mcap)
    peer = statistics.median(times["python mcap iter-file"])
    print(f"file {args.mcap}: {size / 1e6:.1f} MB, {messages} messages, {args.reps} rounds, "
          f"loadavg {os.getloadavg()[0]:.2f}")
    print("| what | median s | min s | messages/s | vs Python `mcap` iter-file |")
    print("|---|---|---|---|---|")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"| {name} | {med:.4f} | {min(ts):.4f} | {messages / med:,.0f} | {peer / med:.1f}× |")


if __name__ == "__main__":
    main()
