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

echo "== cargo test"
cargo test --no-fail-fast

echo "== python interop tests"
export SNAKEFARM_BIN="$PWD/target/debug/snakefarm"
"$venv/bin/python" -m pytest -q --durations=5 tests/python

# --- scale tests (issue 21, owned by scale/): Ray, SeaweedFS and Slurm on this machine; see docs/scale.md ------
echo "== scale tests (Ray cluster, S3 bucket, Slurm)"
bash tests/scale/run.sh
