#!/usr/bin/env bash
# The test command. On a fresh machine it installs what the tests need (the Python packages of the interop tests,
# in a venv under target/), builds once in the dev profile (dependencies optimised, see Cargo.toml), runs the Rust
# tests, then the Python interop tests against the built binary.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

venv="${SNAKEFARM_VENV:-$PWD/target/pyenv}"
req=tests/python/requirements.txt
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$req" "$venv/requirements.txt"; then
  echo "== setting up the Python test venv in $venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$req"
  cp "$req" "$venv/requirements.txt"
fi

# The LeRobot interop tests' venv (tests/lerobot/requirements.txt says why it is separate and what it holds):
# lerobot 0.6.1 needs Python >= 3.12. The first python3.12+ found that runs: on PATH (a pyenv shim that is there
# but not selected fails to run, so each is tried; 3.12 first, the version the pins were frozen with), then
# pyenv's installed versions. Re-installed only when the requirements change. Measured on this machine image:
# 2 min 57 s from PyPI with an empty pip cache (1 min 22 s from the cache), 4.8 GB on disk, most of it the
# nvidia-* wheels; the tests then take about 40 s.
lerobot_venv="${SNAKEFARM_LEROBOT_VENV:-$PWD/target/lerobot-venv}"
lerobot_req=tests/lerobot/requirements.txt
lerobot_python=""
find_python312() {
  local c candidates=()
  for c in python3.12 python3.13 python3.14 python3; do
    command -v "$c" >/dev/null 2>&1 && candidates+=("$(command -v "$c")")
  done
  if command -v pyenv >/dev/null 2>&1; then
    candidates+=("$(pyenv root)"/versions/3.1[2-9]*/bin/python3.1[2-9])
  fi
  for c in "${candidates[@]}"; do
    if [ -x "$c" ] && "$c" -c 'import sys, venv; sys.exit(sys.version_info < (3, 12))' >/dev/null 2>&1; then
      echo "$c"
      return 0
    fi
  done
  return 1
}
echo "== the LeRobot test venv"
if lerobot_python="$(find_python312)"; then
  if [ ! -x "$lerobot_venv/bin/python" ] || ! cmp -s "$lerobot_req" "$lerobot_venv/requirements.txt"; then
    echo "== setting up the LeRobot test venv in $lerobot_venv with $lerobot_python"
    rm -rf "$lerobot_venv"
    "$lerobot_python" -m venv "$lerobot_venv"
    # --no-deps: every package is pinned in the file, and the ones left out on purpose (see its header) stay out.
    "$lerobot_venv/bin/pip" install --quiet --disable-pip-version-check --no-deps -r "$lerobot_req"
    cp "$lerobot_req" "$lerobot_venv/requirements.txt"
  fi
else
  lerobot_python=""
  echo "SKIPPED: lerobot tests need Python >= 3.12 (none found on PATH or under pyenv)"
fi

echo "== cargo test"
cargo test --no-fail-fast

echo "== python interop tests"
export SNAKEFARM_BIN="$PWD/target/debug/snakefarm"
"$venv/bin/python" -m pytest -q --durations=5 tests/python --ignore-glob='*/test_lerobot*'

echo "== LeRobot interop tests"
if [ -n "$lerobot_python" ]; then
  "$lerobot_venv/bin/python" -m pytest -q --durations=5 tests/python/test_lerobot*.py
else
  echo "SKIPPED: lerobot tests need Python >= 3.12"
fi

# --- scale tests (issue 21, owned by scale/): Ray, SeaweedFS and Slurm on this machine; see docs/scale.md ------
echo "== scale tests (Ray cluster, S3 bucket, Slurm)"
bash tests/scale/run.sh
