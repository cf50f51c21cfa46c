"""Shared fixtures of the Python interop tests: the snakefarm binary under test and a scratch directory."""
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def snakefarm():
    """Returns a function that runs the binary with the given arguments and returns the completed process."""
    binary = os.environ.get("SNAKEFARM_BIN", str(ROOT / "target" / "debug" / "snakefarm"))
    assert Path(binary).exists(), f"{binary} missing: build it first (tests/run.sh does)"

    def run(*args, check=True):
        proc = subprocess.run([binary, *map(str, args)], capture_output=True, text=True)
        if check and proc.returncode != 0:
            raise AssertionError(f"snakefarm {' '.join(map(str, args))} exited {proc.returncode}:\n{proc.stderr}")
        return proc

    return run
