#!/usr/bin/env bash
# generate, convert (every profile, 20 and 200 episodes), merge and cat, side by side for two or more snakefarm
# binaries, as whole processes in alternating rounds (benches/ab.py): what docs/performance.md's "Against an
# earlier binary" table comes from.
#
#   SNAKEFARM_BINS="before=/tmp/sf-old after=target/debug/snakefarm" ROUNDS=5 bash benches/ab_suite.sh
#
# Env: SNAKEFARM_BINS (NAME=PATH pairs, the first is the reference), ROUNDS (default 5), WORK (inputs, made once
# with the first binary and kept; default /tmp/snakefarm-ab-suite), PYTHON (default python3).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
: "${SNAKEFARM_BINS:?set SNAKEFARM_BINS to NAME=PATH pairs}"
ROUNDS="${ROUNDS:-5}"
WORK="${WORK:-/tmp/snakefarm-ab-suite}"
PYTHON="${PYTHON:-python3}"
first="${SNAKEFARM_BINS%% *}"
first="${first#*=}"
mkdir -p "$WORK"
make() { # dir, generate args…
    local dir="$WORK/$1"
    shift
    [ -e "$dir/.done" ] || { rm -rf "$dir" && "$first" generate --out "$dir" -q "$@" && touch "$dir/.done"; }
}
make png20 --episodes 20 --frames-per-episode 1000 --image-encoding png
make png200 --episodes 200 --frames-per-episode 1000 --image-encoding png
make raw20 --episodes 20 --frames-per-episode 1000 --seed 7
make long --episodes 1 --frames-per-episode 40000
[ -e "$WORK/ds-a/.done" ] || { rm -rf "$WORK/ds-a" "$WORK/ds-b"; "$first" convert "$WORK"/png20/*.mcap --out "$WORK/ds-a" -q >/dev/null; "$first" convert "$WORK"/raw20/*.mcap --out "$WORK/ds-b" -q >/dev/null; touch "$WORK/ds-a/.done"; }
ab() { "$PYTHON" "$here/ab.py" "$ROUNDS" "$@"; echo; }
ab generate --out {out} --episodes 4 --frames-per-episode 1000 --jobs 1 -q
ab generate --out {out} --episodes 4 --frames-per-episode 1000 --jobs 2 -q
ab convert "$WORK"/png200/*.mcap --out {out} --jobs 2 -q
ab convert "$WORK"/png20/*.mcap --out {out} --jobs 2 -q
ab convert "$WORK"/png20/*.mcap --out {out} --jobs 1 -q
ab convert "$WORK"/raw20/*.mcap --out {out} --jobs 2 -q
ab convert "$WORK"/png20/*.mcap --out {out} --jobs 2 --profile hf -q
ab convert "$WORK"/png20/*.mcap --out {out} --jobs 2 --profile arrow -q
ab merge "$WORK/ds-a" "$WORK/ds-b" --out {out} -q
ab cat "$WORK/long/episode-000000.mcap"
