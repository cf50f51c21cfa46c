"""The sharded run on real engines: Ray (a killed worker node, a failing binary, reruns), Ray into an S3 bucket
(SeaweedFS), and Slurm (a killed and requeued array task). Every result is compared, file by file (sha256), with the
one-machine run of the same shards, and the merged dataset with one `convert` of all the episodes.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from conftest import (
    CONVERT_FLAGS,
    EPISODES,
    FRAMES,
    SEED,
    SHARDS,
    SLURM_DIR,
    farm_args,
    sha256_tree,
    shard_name,
    wait_for,
)

STEPS = 2 * SHARDS + 1


def published(out: Path) -> dict[str, dict[str, str]]:
    """sha256 of every file of every shard and of the merged dataset, by directory."""
    dirs = [f"shards/mcap/{shard_name(i)}" for i in range(SHARDS)]
    dirs += [f"shards/dataset/{shard_name(i)}" for i in range(SHARDS)] + ["dataset"]
    return {d: sha256_tree(out / d) for d in dirs}


def assert_same_as_reference(out: Path, reference: Path) -> None:
    got, want = published(out), published(reference)
    for d in want:
        assert want[d], f"the reference has no files in {d}"
        assert got[d] == want[d], f"{d} differs from the one-machine run"
    assert_same_as_one_convert(out / "dataset", reference / "all")


def table(dataset: Path):
    files = sorted((dataset / "data").rglob("*.parquet"))
    t = pa.concat_tables(pq.read_table(f) for f in files)
    return t.sort_by([("episode_index", "ascending"), ("frame_index", "ascending")])


def assert_same_as_one_convert(merged: Path, single: Path) -> None:
    """Same frames, splits and stats as one `convert` of all the episodes."""
    info_m = json.loads((merged / "meta/info.json").read_text())
    info_s = json.loads((single / "meta/info.json").read_text())
    assert info_m["total_frames"] == info_s["total_frames"] == EPISODES * (FRAMES - 5)  # horizon 5: no future
    assert info_m["total_episodes"] == info_s["total_episodes"] == EPISODES
    assert info_m["splits"] == info_s["splits"]
    assert json.loads((merged / "meta/stats.json").read_text()) == json.loads((single / "meta/stats.json").read_text())
    tm, ts = table(merged), table(single)
    assert tm.num_rows == ts.num_rows == info_s["total_frames"]
    assert tm.column_names == ts.column_names
    assert tm.equals(ts)
    assert pc.count_distinct(tm["episode_index"]).as_py() == EPISODES


def last_line(stdout: str) -> str:
    lines = stdout.strip().splitlines()
    assert lines, "nothing on stdout"
    return lines[-1]


def finish(proc: subprocess.Popen, timeout_s: float) -> tuple[str, str]:
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate(timeout=30)
        pytest.fail(f"the run took longer than {timeout_s} s:\n{stderr[-4000:]}")
    return stdout, stderr


def held_pid(pid_file: Path, proc: subprocess.Popen) -> int:
    """Waits for the held task to write its PID file (or fails at once if the run ended before)."""
    text = wait_for(
        f"{pid_file}", lambda: (pid_file.exists() and pid_file.read_text().strip()) or proc.poll() is not None, 180
    )
    if text is True:
        stdout, stderr = proc.communicate()
        pytest.fail(f"the run ended (exit {proc.returncode}) before the held task started:\n{stderr[-4000:]}")
    assert text.isdigit(), f"{pid_file}: {text!r}"
    return int(text)


def kill_raylet(cluster, pid: int) -> None:
    assert Path(f"/proc/{pid}/comm").read_text().strip() == "raylet", f"{pid} is not a raylet"
    assert pid in cluster.ns.pids(), f"raylet {pid} is not one of the test's namespace"
    os.kill(pid, signal.SIGKILL)


# ---------------------------------------------------------------------------------------------------------------
# Ray, output on a shared filesystem


def test_ray_run_survives_a_killed_worker_node(ray_cluster, reference, work, snakefarm_bin):
    ray_cluster.ensure_workers(2)
    out, pids = work / "ray-out", work / "ray-pids"
    proc = ray_cluster.farm(
        *farm_args(str(out), "--test-hold", "generate:1:150", "--test-pid-dir", str(pids), bin_path=snakefarm_bin)
    )
    kill_raylet(ray_cluster, held_pid(pids / f"generate-{shard_name(1)}.pid", proc))
    stdout, stderr = finish(proc, 300)
    assert proc.returncode == 0, stderr[-4000:]
    assert last_line(stdout) == str(out / "dataset")
    step = f"generate-{shard_name(1)}"
    assert f"{step}: attempt 2 on node" in stderr, stderr[-4000:]
    assert "1 earlier attempt(s) left no marker" in stderr
    assert f"{STEPS}/{STEPS} done" in stderr
    assert json.loads((out / "_markers" / f"{step}.json").read_text())["attempt"] == 2
    assert len(list((out / "_logs").glob(f"{step}.attempt-*.log"))) == 2
    assert_same_as_reference(out, reference)


def test_ray_rerun_skips_done_shards_and_finishes_missing_ones(ray_cluster, reference, work, snakefarm_bin):
    out = work / "ray-out"
    assert (out / "_markers" / "merge.json").exists(), "needs the run of the test before"
    proc = ray_cluster.farm(*farm_args(str(out), bin_path=snakefarm_bin))
    stdout, stderr = finish(proc, 180)
    assert proc.returncode == 0, stderr[-4000:]
    assert last_line(stdout) == str(out / "dataset")
    assert stderr.count("skipped (marker from an earlier run)") == STEPS

    # Other settings into the same output are refused before anything runs.
    other = [a if a != str(SEED) else str(SEED + 1) for a in farm_args(str(out), bin_path=snakefarm_bin)]
    proc = ray_cluster.farm(*other)
    stdout, stderr = finish(proc, 60)
    assert proc.returncode == 2 and stdout == ""
    assert f"{out / '_run.json'} is a different run" in stderr

    # Lose one shard's dataset and the merge: the rerun does those two and nothing else.
    step = f"convert-{shard_name(3)}"
    for path in (out / "_markers" / f"{step}.json", out / "_markers" / "merge.json"):
        path.unlink()
    for path in (out / "shards/dataset" / shard_name(3), out / "dataset"):
        subprocess.run(["rm", "-r", str(path)], check=True)
    proc = ray_cluster.farm(*farm_args(str(out), bin_path=snakefarm_bin))
    stdout, stderr = finish(proc, 180)
    assert proc.returncode == 0, stderr[-4000:]
    assert stderr.count("skipped (marker from an earlier run)") == STEPS - 2
    assert f"done: {step} (attempt 2" in stderr and "done: merge (attempt 2" in stderr
    assert_same_as_reference(out, reference)


def test_ray_failed_binary_is_retried_then_reported_with_its_log(ray_cluster, reference, work, snakefarm_bin):
    ray_cluster.ensure_workers(2)
    out, state = work / "ray-flaky", work / "flaky"
    state.mkdir()
    # Shipped with the job (--ship-bin → runtime_env working_dir): fails the first convert of shard 1 and every
    # convert of shard 2, and runs the real binary otherwise.
    wrapper = state / "snakefarm"
    wrapper.write_text(f"""#!/usr/bin/env bash
case "$*" in
  *"convert shards/mcap/{shard_name(1)}"*)
    if mkdir "{state}/failed-once" 2>/dev/null; then echo "injected failure" >&2; exit 1; fi ;;
  *"convert shards/mcap/{shard_name(2)}"*) echo "injected permanent failure" >&2; exit 1 ;;
esac
exec "{snakefarm_bin}" "$@"
""")
    proc = ray_cluster.farm(*farm_args(str(out), "--ship-bin", str(wrapper), "--max-retries", "2"))
    stdout, stderr = finish(proc, 240)
    assert proc.returncode == 1, stderr[-4000:]
    assert stdout.strip() == "", "no dataset path when the run failed"
    flaky, broken = f"convert-{shard_name(1)}", f"convert-{shard_name(2)}"
    assert json.loads((out / "_markers" / f"{flaky}.json").read_text())["attempt"] == 2  # retry_exceptions
    logs = sorted((out / "_logs").glob(f"{broken}.attempt-*.log"))
    assert len(logs) == 3  # the first attempt and max_retries = 2
    assert f"FAILED {broken}: attempt 3: snakefarm exited with code 1; log: {logs[-1]}" in stderr, stderr[-4000:]
    assert "injected permanent failure" in logs[-1].read_text()
    assert f"FAILED merge: not run: {broken} failed" in stderr
    assert f"2/{STEPS} tasks failed" in stderr
    assert not (out / "dataset").exists() and not (out / "shards/dataset" / shard_name(2)).exists()

    # The rerun (with the real binary) does only the two missing steps.
    proc = ray_cluster.farm(*farm_args(str(out), bin_path=snakefarm_bin))
    stdout, stderr = finish(proc, 180)
    assert proc.returncode == 0, stderr[-4000:]
    assert stderr.count("skipped (marker from an earlier run)") == STEPS - 2
    assert last_line(stdout) == str(out / "dataset")
    assert_same_as_reference(out, reference)


# ---------------------------------------------------------------------------------------------------------------
# Ray, output in an S3 bucket (SeaweedFS)


def test_s3_run_survives_a_killed_worker_node_and_rerun_skips_every_shard(
    ray_cluster, seaweed, reference, work, snakefarm_bin
):
    ray_cluster.ensure_workers(2)
    url, pids = "s3://datasets/runs/one", work / "s3-pids"
    args = farm_args(url, "--test-hold", "convert:2:150", "--test-pid-dir", str(pids), "--endpoint-url",
                     seaweed.endpoint, "--scratch", str(work / "s3-scratch"), bin_path=snakefarm_bin)  # fmt: skip
    proc = ray_cluster.farm(*args, env=seaweed.env)
    kill_raylet(ray_cluster, held_pid(pids / f"convert-{shard_name(2)}.pid", proc))
    stdout, stderr = finish(proc, 300)
    assert proc.returncode == 0, stderr[-4000:]
    assert last_line(stdout) == f"{url}/dataset"
    step = f"convert-{shard_name(2)}"
    assert f"{step}: attempt 2 on node" in stderr and "1 earlier attempt(s) left no marker" in stderr
    keys = seaweed.tool("ls", url).stdout.split()
    assert f"runs/one/_markers/{step}.json" in keys and "runs/one/_markers/merge.json" in keys
    assert sum(1 for k in keys if k.startswith(f"runs/one/_logs/{step}.attempt-")) == 2
    local = work / "s3-copy"
    for sub in ("shards", "dataset"):
        seaweed.tool("get", f"{url}/{sub}", local / sub)
    assert_same_as_reference(local, reference)

    # Rerun, with the endpoint from AWS_ENDPOINT_URL this time: every step is skipped.
    proc = ray_cluster.farm(*farm_args(url, bin_path=snakefarm_bin),
                            env={**seaweed.env, "AWS_ENDPOINT_URL": seaweed.endpoint})  # fmt: skip
    stdout, stderr = finish(proc, 180)
    assert proc.returncode == 0, stderr[-4000:]
    assert last_line(stdout) == f"{url}/dataset"
    assert stderr.count("skipped (marker from an earlier run)") == STEPS
    assert seaweed.tool("ls", url).stdout.split() == keys, "a skipped rerun wrote nothing"


# ---------------------------------------------------------------------------------------------------------------
# Slurm on the host's loopback


def test_slurm_array_with_a_killed_and_requeued_task_equals_the_ray_run(slurm, reference, work, snakefarm_bin):
    out, pids = work / "slurm-out", work / "slurm-pids"
    argv = ["bash", SLURM_DIR / "submit.sh", "--episodes", EPISODES, "--frames-per-episode", FRAMES, "--shards",
            SHARDS, "--seed", SEED, "--out", out, "--bin", snakefarm_bin, "--generate-flags", "--width 32 --height 24",
            "--wait", "--", *CONVERT_FLAGS]  # fmt: skip
    argv = list(map(str, argv))
    hold = {"SNAKEFARM_TEST_HOLD": "generate:1:150", "SNAKEFARM_TEST_PID_DIR": str(pids)}
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**slurm.env, **hold})  # fmt: skip
    held_pid(pids / f"generate-{shard_name(1)}.pid", proc)
    running = lambda: slurm.run("squeue", "-h", "-n", "snakefarm-generate", "-t", "RUNNING", "-o", "%i").stdout
    task = next(t for t in running().split() if t.endswith("_1"))
    slurm.run("scontrol", "requeue", task)  # kills the running task and queues it again
    state = lambda: slurm.run("squeue", "-h", "-j", task, "-o", "%T", check=False).stdout.strip()
    wait_for(f"{task} to be pending again", lambda: state() == "PENDING", 60)
    slurm.run("scontrol", "update", f"JobId={task}", "StartTime=now")  # no requeue back-off
    stdout, stderr = finish(proc, 240)
    assert proc.returncode == 0, stderr + "".join(p.read_text() for p in (out / "_logs").glob("*.log"))
    assert last_line(stdout) == str(out / "dataset")
    step = f"generate-{shard_name(1)}"
    logs = sorted((out / "_logs").glob(f"{step}.attempt-*.log"), key=lambda p: p.stat().st_mtime)
    assert len(logs) == 2 and "restart 1" in logs[-1].read_text() and "earlier attempt(s)" in logs[-1].read_text()
    assert json.loads((out / "_markers" / f"{step}.json").read_text())["attempt"] == 2
    assert_same_as_reference(out, reference)
    ray_out = work / "ray-out"
    if (ray_out / "_markers" / "merge.json").exists():
        assert published(out) == published(ray_out)

    # Resubmitting the finished run does nothing: no step starts an attempt.
    before = sorted(p.name for p in (out / "_logs").glob("*.attempt-*.log"))
    proc = subprocess.run(argv, capture_output=True, text=True, env=slurm.env, timeout=180)
    assert proc.returncode == 0, proc.stderr
    assert last_line(proc.stdout) == str(out / "dataset")
    assert sorted(p.name for p in (out / "_logs").glob("*.attempt-*.log")) == before
