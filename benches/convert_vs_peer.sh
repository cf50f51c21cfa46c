#!/usr/bin/env bash
# snakefarm convert vs the Python peer (mcap_to_parquet.py) on the same files, in one run. Inputs: the peer's
# default scene, its --noise 6 variant, our own episodes (RawImage, which the peer cannot read) and our episodes
# written with `generate --image-encoding png` (CompressedImage, which the peer reads with --camera-topic
# /camera/image --pose-topic /snake/head_pose); each at 1x and 10x size. snakefarm runs with
# --jobs 1 and --jobs 2. Prints one table: command, rows/s, MB/s (input MCAP bytes), rows per CPU-second
# (user + sys: less sensitive than wall clock to other load on a shared machine), peak RSS (/usr/bin/time -v),
# ratio to the peer on the same input (wall, and per CPU-second), median of $REPS runs; then the load average.
#
#   SNAKEFARM_BIN=target/release/snakefarm bash benches/convert_vs_peer.sh          # what the lead runs
#   SNAKEFARM_BIN=target/debug/snakefarm FRAMES=400 OUR_EPISODES=2 REPS=1 bash benches/convert_vs_peer.sh   # smoke
#
# Env: SNAKEFARM_PEERS_DIR (the peers' folder: mcap_to_parquet.py, write_mcap.py, setup.sh; default ../shared/peers
# beside the repository), PEERS_VENV (the peer's venv), WORK (scratch,
# default /tmp/snakefarm-convert-bench), FRAMES (peer frames at 1x, default 20000), OUR_EPISODES (at 1x,
# default 20, 1000 frames each), REPS (default 3), ONLY (a space-separated subset of the input names).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BIN="${SNAKEFARM_BIN:-$ROOT/target/release/snakefarm}"
PEERS_DIR="${SNAKEFARM_PEERS_DIR:-$ROOT/../shared/peers}"
[ -f "$PEERS_DIR/mcap_to_parquet.py" ] || {
  echo "no Python peer at $PEERS_DIR: set SNAKEFARM_PEERS_DIR to the folder holding mcap_to_parquet.py and write_mcap.py (the project's shared/peers)" >&2
  exit 2
}
PY="${PEERS_VENV:-${XDG_CACHE_HOME:-$HOME/.cache}/snakefarm-peers/venv}/bin/python"
WORK="${WORK:-/tmp/snakefarm-convert-bench}"
FRAMES="${FRAMES:-20000}"; OUR_EPISODES="${OUR_EPISODES:-20}"; REPS="${REPS:-3}"
[ -x "$BIN" ] || { echo "no snakefarm binary at $BIN (set SNAKEFARM_BIN)" >&2; exit 2; }
[ -x "$PY" ] || bash "$PEERS_DIR/setup.sh"
mkdir -p "$WORK"

# --- inputs: name -> list of MCAP files ------------------------------------------------------------------------
declare -A INPUT
make_peer() {  # name noise frames
  local f="$WORK/peer-$1.mcap"
  [ -f "$f" ] || "$PY" "$PEERS_DIR/write_mcap.py" "$f" --frames "$3" --noise "$2" >/dev/null 2>&1
  INPUT[$1]="$f"
}
make_ours() {  # name episodes [generate flags...]
  local name="$1" d="$WORK/ours-$1" n="$2"; shift 2
  [ -d "$d" ] || "$BIN" generate --out "$d" --episodes "$n" --frames-per-episode 1000 -q "$@"
  INPUT[$name]="$(ls "$d"/*.mcap | tr '\n' ' ')"
}
make_peer peer-default-1x 0 "$FRAMES"
make_peer peer-default-10x 0 $((FRAMES * 10))
make_peer peer-noise6-1x 6 "$FRAMES"
make_peer peer-noise6-10x 6 $((FRAMES * 10))
make_ours ours-1x "$OUR_EPISODES"
make_ours ours-10x $((OUR_EPISODES * 10))
make_ours ourspng-1x "$OUR_EPISODES" --image-encoding png
make_ours ourspng-10x $((OUR_EPISODES * 10)) --image-encoding png

# --- one timed run: prints "seconds peak_rss_kb cpu_seconds" ------------------------------------------------------
timed() {  # out_dir log cmd...
  local out="$1" log="$2"; shift 2
  rm -rf "$out"
  /usr/bin/time -v "$@" > "$log.stdout" 2> "$log" || { echo "FAILED: $* (see $log)" >&2; return 1; }
  local wall rss cpu
  wall=$(awk '/Elapsed \(wall clock\)/{print $NF}' "$log" | awk -F: '{ if (NF==3) print $1*3600+$2*60+$3; else print $1*60+$2 }')
  rss=$(awk '/Maximum resident set size/{print $NF}' "$log")
  cpu=$(awk '/User time \(seconds\)|System time \(seconds\)/{s += $NF} END{print s}' "$log")
  echo "$wall $rss $cpu"
}
rows_of() {  # dataset dir -> rows (sum over parquet files)
  local dir="$1"; [ -d "$1/data" ] && dir="$1/data"   # ours: frames under data/, metadata beside them
  "$PY" -c "import pyarrow.dataset as d,sys; print(d.dataset(sys.argv[1], format='parquet').count_rows())" "$dir"
}
median() { sort -g | awk '{a[NR]=$1} END{print a[int((NR+1)/2)]}'; }

printf '%-18s %-26s %10s %9s %11s %9s %8s %8s\n' input command rows/s MB/s rows/cpu-s RSS_MB ratio cpu-ratio
declare -A PEER_RPS PEER_RPC
for name in ${ONLY:-peer-default-1x peer-default-10x peer-noise6-1x peer-noise6-10x ours-1x ours-10x ourspng-1x ourspng-10x}; do
  # shellcheck disable=SC2206
  files=(${INPUT[$name]})
  bytes=$(du -cbL "${files[@]}" | tail -1 | cut -f1)
  peer_topics=()
  if [[ $name == peer-* ]]; then
    topics=(--image-topic /camera --pose-topic /snake/head --episode-seconds 50)
  else
    topics=()
    if [[ $name == ourspng-* ]]; then
      # Like for like: both read the camera and the head pose only (the same columns' worth of input).
      peer_topics=(--camera-topic /camera/image --pose-topic /snake/head_pose)
      topics=(--image-topic /camera/image --pose-topic /snake/head_pose)
    fi
  fi
  for cmd in peer sf-j1 sf-j2; do
    if [[ $cmd == peer && $name == ours-* ]]; then
      continue  # the peer reads only CompressedImage: our RawImage episodes are compared via ourspng-*
    fi
    secs=(); rsss=(); cpus=(); rows=0
    for r in $(seq 1 "$REPS"); do
      out="$WORK/out-$name-$cmd"; log="$WORK/log-$name-$cmd-$r.txt"
      case $cmd in
        peer) res=$(timed "$out" "$log" "$PY" "$PEERS_DIR/mcap_to_parquet.py" "${files[@]}" --out "$out" "${peer_topics[@]}") ;;
        sf-j1) res=$(timed "$out" "$log" "$BIN" convert "${files[@]}" --out "$out" --jobs 1 -q "${topics[@]}") ;;
        sf-j2) res=$(timed "$out" "$log" "$BIN" convert "${files[@]}" --out "$out" --jobs 2 -q "${topics[@]}") ;;
      esac
      read -r w k c <<< "$res"
      secs+=("$w"); rsss+=("$k"); cpus+=("$c")
      [ "$r" = 1 ] && rows=$(rows_of "$out")
    done
    s=$(printf '%s\n' "${secs[@]}" | median); rss=$(printf '%s\n' "${rsss[@]}" | median)
    cpu=$(printf '%s\n' "${cpus[@]}" | median)
    rpc=$(awk -v n="$rows" -v s="$cpu" 'BEGIN{printf "%.0f", n / (s > 0 ? s : 0.001)}')
    rps=$(awk -v n="$rows" -v s="$s" 'BEGIN{printf "%.0f", n / (s > 0 ? s : 0.001)}')
    mbs=$(awk -v b="$bytes" -v s="$s" 'BEGIN{printf "%.1f", b / 1e6 / (s > 0 ? s : 0.001)}')
    [ "$cmd" = peer ] && PEER_RPS[$name]=$rps && PEER_RPC[$name]=$rpc
    ratio="-"; cratio="-"
    [ -n "${PEER_RPS[$name]:-}" ] && ratio=$(awk -v a="$rps" -v b="${PEER_RPS[$name]}" 'BEGIN{printf "%.2fx", a / b}')
    [ -n "${PEER_RPC[$name]:-}" ] && cratio=$(awk -v a="$rpc" -v b="${PEER_RPC[$name]}" 'BEGIN{printf "%.2fx", a / b}')
    printf '%-18s %-26s %10s %9s %11s %9.0f %8s %8s\n' "$name" "$cmd (${rows} rows)" "$rps" "$mbs" "$rpc" "$(awk -v k="$rss" 'BEGIN{print k/1024}')" "$ratio" "$cratio"
  done
done
echo "load average: $(cut -d' ' -f1-3 /proc/loadavg) (on $(nproc) CPUs)"
echo "(median of $REPS; MB/s over the input MCAP bytes; ratio = rows/s over the peer's on the same input;"
echo " ours-* (RawImage) has no peer run: the peer reads only CompressedImage; ourspng-* are the same kind of"
echo " episodes with PNG frames, which the peer reads. binary: $BIN)"
