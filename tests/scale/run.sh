#!/usr/bin/env bash
# The scale tests (tests/scale/test_scale.py): Ray, SeaweedFS and Slurm on this machine, against the binary in
# SNAKEFARM_BIN (default target/debug/snakefarm). On a fresh machine it installs what they need: a venv under
# target/scale-venv from tests/scale/requirements.txt, and Debian's slurm-wlm and munge with apt-get. Needs root
# (network namespaces, the Slurm daemons). Takes a few minutes.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."

venv="${SCALE_VENV:-$PWD/target/scale-venv}"
req=tests/scale/requirements.txt
if [ ! -x "$venv/bin/python" ] || ! cat "$req" scale/requirements.txt | cmp -s - "$venv/requirements.txt"; then
  echo "== setting up the scale test venv in $venv"
  python3 -m venv "$venv"
  "$venv/bin/pip" install --quiet --disable-pip-version-check -r "$req"
  cat "$req" scale/requirements.txt >"$venv/requirements.txt"
fi
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  echo "== installing slurm-wlm and munge"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

export SNAKEFARM_BIN="${SNAKEFARM_BIN:-$PWD/target/debug/snakefarm}"
cd tests/scale
exec timeout 900 "$venv/bin/python" -m pytest -q --durations=0 -p no:cacheprovider test_scale.py
