#!/usr/bin/env python3
"""The floor of writing incompressible frames: CPU (user + system, getrusage) per frame to write
`--episodes` files of `--frames` frames of random bytes (one 128×128 RGB8 frame plus 64 bytes of message
framing each) through a 256 KB buffer, fsync each, then read each back and sha256 it: what `generate` does
with an episode whose frames sensor noise made incompressible (stored uncompressed), without its CRCs and
copies. Median of `--rounds`.

    python3 benches/write_floor.py [--rounds 5] [--episodes 8] [--frames 150]"""
import argparse
import hashlib
import os
import resource
import statistics
import tempfile

FRAME_BYTES = 128 * 128 * 3 + 64


def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=150)
    args = ap.parse_args()
    data = os.urandom(FRAME_BYTES * args.frames)
    frames = args.episodes * args.frames
    write, digest = [], []
    with tempfile.TemporaryDirectory(prefix="snakefarm-write-floor-") as scratch:
        for _ in range(args.rounds):
            w = s = 0.0
            for e in range(args.episodes):
                path = os.path.join(scratch, f"episode-{e}.bin")
                t0 = cpu()
                with open(path, "wb", buffering=256 * 1024) as f:
                    for i in range(args.frames):
                        f.write(data[i * FRAME_BYTES:(i + 1) * FRAME_BYTES])
                    f.flush()
                    os.fsync(f.fileno())
                t1 = cpu()
                h = hashlib.sha256()
                with open(path, "rb") as f:
                    while block := f.read(1 << 20):
                        h.update(block)
                t2 = cpu()
                w += t1 - t0
                s += t2 - t1
                os.remove(path)
            write.append(w / frames * 1e6)
            digest.append(s / frames * 1e6)
    load = " ".join(open("/proc/loadavg").read().split()[:3]) if os.path.exists("/proc/loadavg") else "?"
    print(f"{args.episodes} × {args.frames} frames of {FRAME_BYTES} random bytes, median of {args.rounds} "
          f"rounds, load {load}")
    print("| step | CPU µs/frame |\n|---|---|")
    print(f"| write (256 KB buffer) + fsync | {statistics.median(write):.1f} |")
    print(f"| read back + sha256 | {statistics.median(digest):.1f} |")
    print(f"| both | {statistics.median([a + b for a, b in zip(write, digest)]):.1f} |")


if __name__ == "__main__":
    main()
