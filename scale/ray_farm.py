#!/usr/bin/env python3
"""Run snakefarm's generate → convert → merge as shards on a Ray cluster, into a directory or an S3 bucket.

    python scale/ray_farm.py --address HOST:PORT --episodes N --frames-per-episode F --shards K --seed S \\
        --out DIR|s3://bucket/prefix [-- convert flags]

`generate` runs as K tasks (`--shard-index i --shard-count K`), `convert` of each shard as a task that depends on
its generate task, and `merge` of the K shard datasets as one task at the end. Ray schedules the tasks and
retries them: on the loss of a worker (`max_retries`) and on a failed binary (`retry_exceptions`). Each attempt
works in its own scratch directory and publishes atomically (see `Store` below); a completion marker per step
makes a rerun skip what is done. Progress (done/total, and the log of each failed attempt) goes to stderr; the last
line of stdout is the merged dataset's path or URL.

The `snakefarm` binary: by default each task runs `snakefarm` from the PATH of its node (`--bin PATH` names
another path, the same on every node). With `--ship-bin` the driver's binary travels with the job instead
(Ray's `runtime_env` `working_dir`), so the nodes need only Python with `scale/requirements.txt`.

Object storage (`--out s3://bucket/prefix`) goes through boto3: credentials come from the usual AWS_* variables
(or the nodes' own AWS config), the endpoint of an S3-compatible server from `--endpoint-url` or
`AWS_ENDPOINT_URL`. The driver forwards the AWS_* variables it has to the tasks (`--no-forward-aws-env` to rely
on the nodes' own).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

# ---------------------------------------------------------------------------------------------------------------
# Stores
#
# Where a distributed snakefarm run keeps its shards, logs and completion markers: a directory or an S3 bucket.
#
# Both stores publish a finished step atomically, so that a reader never sees half a shard:
# - `LocalStore` (a directory on a filesystem every node mounts): the step is written into a scratch directory
#   under `<out>/_scratch/` and renamed into place; the completion marker is created with `link(2)`, which fails
#   when the marker exists, so exactly one attempt writes it.
# - `S3Store` (`s3://bucket/prefix`, any S3-compatible server): the step is written into a node-local scratch
#   directory, uploaded, and then the marker is put with `If-None-Match: *`, which the server refuses (412) when
#   the marker exists. Servers that ignore that header let two attempts that finish at the same moment both write
#   the marker; since the same settings give the same bytes, both upload the same objects and the race is benign.
#
# Layout (the same in both):
#     _run.json                                   the run's settings; a rerun must match them
#     shards/mcap/shard-IIIII-of-KKKKK/           `snakefarm generate --shard-index I --shard-count K`
#     shards/dataset/shard-IIIII-of-KKKKK/        `snakefarm convert` of that shard
#     dataset/                                    `snakefarm merge` of the shard datasets
#     _markers/{generate,convert}-IIIII-of-KKKKK.json, _markers/merge.json
#     _logs/<step>.attempt-<time>-<id>.log        one log per attempt (also the attempt count of a retry)


def shard_name(index: int, count: int) -> str:
    return f"shard-{index:05d}-of-{count:05d}"


class StoreError(Exception):
    """A store cannot be read or written (names the path or URL)."""


@dataclass(frozen=True)
class LocalStore:
    root: str

    def url(self, key: str) -> str:
        return str(Path(self.root, key))

    def prepare(self) -> None:
        for sub in ("_markers", "_logs", "_scratch", "shards/mcap", "shards/dataset"):
            Path(self.root, sub).mkdir(parents=True, exist_ok=True)

    def scratch(self, step: str) -> Path:
        """A fresh per-attempt directory on the same filesystem as the output (so publishing is a rename)."""
        base = Path(self.root, "_scratch")
        base.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f"{step}.", dir=base))

    def read_text(self, key: str) -> str | None:
        try:
            return Path(self.root, key).read_text()
        except FileNotFoundError:
            return None

    def create_if_absent(self, key: str, text: str) -> bool:
        """Writes `key` with `text` unless it exists; True when this call wrote it."""
        final = Path(self.root, key)
        final.parent.mkdir(parents=True, exist_ok=True)
        tmp = final.with_name(f".{final.name}.{uuid.uuid4().hex}")
        tmp.write_text(text)
        try:
            os.link(tmp, final)
            return True
        except FileExistsError:
            return False
        finally:
            tmp.unlink()

    def put_text(self, key: str, text: str) -> None:
        final = Path(self.root, key)
        final.parent.mkdir(parents=True, exist_ok=True)
        final.write_text(text)

    def publish_dir(self, local: Path, key: str) -> None:
        """Renames a finished scratch directory into place. If another attempt got there first, its copy (the
        same bytes, since the output is deterministic) is kept and this one is dropped."""
        final = Path(self.root, key)
        final.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(local, final)
        except OSError:
            if not final.is_dir():
                raise
            shutil.rmtree(local)

    def stage(self, key: str, local: Path) -> None:
        """Makes the directory `key` appear at `local` (inside a scratch directory): here, a symlink."""
        path = Path(self.root, key)
        if not path.is_dir():
            raise StoreError(f"{path} does not exist")
        local.parent.mkdir(parents=True, exist_ok=True)
        local.symlink_to(path, target_is_directory=True)

    def list_keys(self, prefix: str) -> list[str]:
        base = Path(self.root)
        parent = Path(self.root, prefix).parent
        if not parent.is_dir():
            return []
        out = []
        for p in parent.iterdir():
            key = str(p.relative_to(base))
            if key.startswith(prefix):
                out.append(key)
        return sorted(out)


def _s3_client(endpoint_url: str | None):
    import boto3
    from botocore.config import Config

    return boto3.client(
        "s3",
        endpoint_url=endpoint_url or None,
        config=Config(retries={"max_attempts": 5, "mode": "standard"}),
    )


@dataclass
class S3Store:
    bucket: str
    prefix: str
    endpoint_url: str | None
    scratch_root: str | None
    _client: object = field(default=None, init=False, repr=False, compare=False)

    def __getstate__(self) -> dict:
        # boto3 clients are not picklable: Ray ships the store to each task, which makes its own client.
        return {k: v for k, v in self.__dict__.items() if k != "_client"}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _client=None)

    def _key(self, key: str) -> str:
        return f"{self.prefix}/{key}" if self.prefix else key

    def url(self, key: str) -> str:
        return f"s3://{self.bucket}/{self._key(key)}"

    @property
    def client(self):
        if self._client is None:
            self._client = _s3_client(self.endpoint_url)
        return self._client

    def prepare(self) -> None:
        from botocore.exceptions import ClientError

        try:
            self.client.head_bucket(Bucket=self.bucket)
        except ClientError as err:
            raise StoreError(f"bucket s3://{self.bucket} cannot be reached: {err}") from err

    def scratch(self, step: str) -> Path:
        if self.scratch_root:
            Path(self.scratch_root).mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f"snakefarm-{step}.", dir=self.scratch_root))

    def read_text(self, key: str) -> str | None:
        from botocore.exceptions import ClientError

        try:
            obj = self.client.get_object(Bucket=self.bucket, Key=self._key(key))
        except ClientError as err:
            if err.response.get("Error", {}).get("Code") in ("NoSuchKey", "404"):
                return None
            raise
        return obj["Body"].read().decode()

    def create_if_absent(self, key: str, text: str) -> bool:
        from botocore.exceptions import ClientError

        try:
            self.client.put_object(
                Bucket=self.bucket, Key=self._key(key), Body=text.encode(), IfNoneMatch="*"
            )
            return True
        except ClientError as err:
            status = err.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
            if status in (409, 412):
                return False
            raise

    def put_text(self, key: str, text: str) -> None:
        self.client.put_object(Bucket=self.bucket, Key=self._key(key), Body=text.encode())

    def publish_dir(self, local: Path, key: str) -> None:
        """Uploads every file of a finished scratch directory under `key/` (the marker, written after, is what
        makes it count), then removes the scratch directory."""
        for path in sorted(p for p in local.rglob("*") if p.is_file()):
            rel = path.relative_to(local).as_posix()
            self.client.upload_file(str(path), self.bucket, self._key(f"{key}/{rel}"))
        shutil.rmtree(local)

    def stage(self, key: str, local: Path) -> None:
        """Makes the directory `key` appear at `local` (inside a scratch directory): downloads its objects."""
        prefix = self._key(key) + "/"
        n = 0
        for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=prefix):
            for obj in page.get("Contents", []):
                dest = local / obj["Key"][len(prefix) :]
                dest.parent.mkdir(parents=True, exist_ok=True)
                self.client.download_file(self.bucket, obj["Key"], str(dest))
                n += 1
        if n == 0:
            raise StoreError(f"{self.url(key)} holds no objects")

    def list_keys(self, prefix: str) -> list[str]:
        full = self._key(prefix)
        strip = len(self._key(""))
        out = []
        for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=full):
            out.extend(obj["Key"][strip:] for obj in page.get("Contents", []))
        return sorted(out)




def open_store(out: str, endpoint_url: str | None, scratch_root: str | None):
    """`s3://bucket/prefix` → S3Store, anything else → LocalStore of that directory (made absolute)."""
    if out.startswith("s3://"):
        bucket, _, prefix = out[len("s3://") :].partition("/")
        if not bucket:
            raise StoreError(f"{out}: no bucket name")
        return S3Store(bucket, prefix.strip("/"), endpoint_url, scratch_root)
    return LocalStore(str(Path(out).resolve()))


def dumps(value) -> str:
    return json.dumps(value, indent=2, sort_keys=True) + "\n"


# ---------------------------------------------------------------------------------------------------------------
# Steps: each runs the binary once in a fresh scratch directory and publishes its output with a marker.


class StepFailed(Exception):
    """An attempt of a step ended with a failed binary; `log_url` is that attempt's log."""

    def __init__(self, step: str, log_url: str, reason: str):
        super().__init__(step, log_url, reason)
        self.step = step
        self.log_url = log_url
        self.reason = reason

    def __str__(self) -> str:
        return f"{self.step}: {self.reason} (log: {self.log_url})"


@dataclass(frozen=True)
class Spec:
    """What every task needs to know about the run (shipped to the tasks by Ray)."""

    bin: str | None
    ship_bin: bool
    episodes: int
    frames_per_episode: int
    shards: int
    seed: int
    jobs_per_task: int
    generate_flags: tuple[str, ...]
    config_toml: str | None
    convert_flags: tuple[str, ...]
    test_hold: tuple[str, int, float] | None = None
    test_pid_dir: str | None = None

    def identity(self) -> dict:
        """The settings that decide the bytes of the output: a rerun into the same --out must match them."""
        return {
            "episodes": self.episodes,
            "frames_per_episode": self.frames_per_episode,
            "shards": self.shards,
            "seed": self.seed,
            "generate_flags": list(self.generate_flags),
            "config_toml_sha256": hashlib.sha256(self.config_toml.encode()).hexdigest()
            if self.config_toml is not None
            else None,
            "convert_flags": list(self.convert_flags),
        }


def binary(spec: Spec) -> str:
    if spec.ship_bin:
        shipped = Path.cwd() / "snakefarm"  # runtime_env working_dir: the task's cwd is the unpacked job dir
        shipped.chmod(0o755)  # Ray's package upload does not keep the mode bits
        return str(shipped)
    found = spec.bin or shutil.which("snakefarm")
    if not found:
        raise FileNotFoundError(f"no snakefarm binary on PATH of node {socket.gethostname()} (give --bin)")
    return found


def raylet_pid() -> int | None:
    """The PID of the raylet that started this worker (walks up the parents), for the fault test."""
    pid = os.getpid()
    for _ in range(8):
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            return None
        comm = stat[stat.index("(") + 1 : stat.rindex(")")]
        if comm == "raylet":
            return pid
        pid = int(stat[stat.rindex(")") + 2 :].split()[1])
        if pid <= 1:
            return None
    return None


def node_description() -> str:
    try:
        import ray

        node_id = ray.get_runtime_context().get_node_id()[:12]
    except Exception:  # outside Ray (never in a task); the host name still says something
        node_id = "?"
    return f"node {node_id} ({socket.gethostname()}, raylet pid {raylet_pid()})"


def _die_with_parent() -> None:
    """Runs in the child before exec: SIGKILL it when the task's worker dies (a lost node leaves no orphans)."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def sha256_tree(root: Path) -> dict[str, str]:
    out = {}
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        out[path.relative_to(root).as_posix()] = h.hexdigest()
    return out


def run_step(spec: Spec, store, step: str, publish_key: str, command) -> dict:
    """Runs one attempt of `step` unless its marker exists.

    `command(scratch)` stages the inputs under `scratch` and returns the argv. The binary runs in `scratch` with
    paths relative to it that mirror the store's layout (`shards/mcap/shard-…` in, `shards/dataset/shard-…` out),
    so the paths a dataset records are the same on every node and attempt, and the same as those of one machine
    running `cd OUT && snakefarm convert shards/mcap/shard-… --out shards/dataset/shard-…`.
    """
    marker_key = f"_markers/{step}.json"
    done = store.read_text(marker_key)
    if done is not None:
        marker = json.loads(done)
        marker["skipped"] = True
        return marker
    earlier = store.list_keys(f"_logs/{step}.attempt-")
    attempt = len(earlier) + 1
    attempt_id = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + uuid.uuid4().hex[:8]
    log_key = f"_logs/{step}.attempt-{attempt_id}.log"
    header = f"{step}: attempt {attempt} on {node_description()}"
    if earlier:
        header += f"; a retry: {len(earlier)} earlier attempt(s) left no marker: " + ", ".join(map(store.url, earlier))
    print(header, file=sys.stderr, flush=True)  # Ray forwards a task's stderr to the driver
    store.put_text(log_key, header + "\n")
    scratch = store.scratch(step)
    log_path = Path(store.url(log_key)) if isinstance(store, LocalStore) else scratch / "attempt.log"
    try:
        if spec.test_hold and step.startswith(f"{spec.test_hold[0]}-") and attempt == 1:
            if step.endswith(shard_name(spec.test_hold[1], spec.shards)) or spec.test_hold[0] == "merge":
                pid_file = Path(spec.test_pid_dir or scratch, f"{step}.pid")
                pid_file.parent.mkdir(parents=True, exist_ok=True)
                pid_file.write_text(f"{raylet_pid()}\n")
                time.sleep(spec.test_hold[2])
        argv = command(scratch)
        out_dir = scratch / publish_key
        report = scratch / "report.json"
        with open(log_path, "a") as log, open(report, "wb") as stdout:
            log.write("$ " + " ".join(argv) + "\n")
            log.flush()
            started = time.monotonic()
            rc = subprocess.run(
                argv, stdout=stdout, stderr=log, cwd=scratch, preexec_fn=_die_with_parent, check=False
            ).returncode
            seconds = time.monotonic() - started
            log.write(f"exit code {rc} after {seconds:.2f} s\n")
        if rc not in (0, 3):  # 3: finished, but some input was dropped (kept, and said in the marker)
            raise StepFailed(step, store.url(log_key), f"attempt {attempt}: snakefarm exited with code {rc}")
        marker = {
            "step": step,
            "attempt": attempt,
            "exit_code": rc,
            "seconds": round(seconds, 3),
            "node": socket.gethostname(),
            "url": store.url(publish_key),
            "log": store.url(log_key),
            "files": sha256_tree(out_dir),
        }
        text = report.read_text().strip()
        if text:
            marker["report"] = json.loads(text)
        store.publish_dir(out_dir, publish_key)
        if not store.create_if_absent(marker_key, dumps(marker)):
            marker = json.loads(store.read_text(marker_key))  # another attempt finished first: the same bytes
        with open(log_path, "a") as log:
            log.write(f"published {store.url(publish_key)}\n")
        return marker
    finally:
        if not isinstance(store, LocalStore) and log_path.exists():
            store.put_text(log_key, log_path.read_text())
        shutil.rmtree(scratch, ignore_errors=True)


def generate_task(spec: Spec, store, index: int) -> dict:
    name = shard_name(index, spec.shards)
    key = f"shards/mcap/{name}"

    def command(scratch: Path) -> list[str]:
        argv = [binary(spec), "-q", "generate", "--out", key]
        if spec.config_toml is not None:
            (scratch / "config.toml").write_text(spec.config_toml)
            argv += ["--config", "config.toml"]
        return argv + [
            "--episodes", str(spec.episodes),
            "--frames-per-episode", str(spec.frames_per_episode),
            "--seed", str(spec.seed),
            "--shard-index", str(index),
            "--shard-count", str(spec.shards),
            "--jobs", str(spec.jobs_per_task),
            *spec.generate_flags,
        ]  # fmt: skip

    return run_step(spec, store, f"generate-{name}", key, command)


def convert_task(spec: Spec, store, index: int, _generated: dict) -> dict:
    name = shard_name(index, spec.shards)
    key = f"shards/dataset/{name}"

    def command(scratch: Path) -> list[str]:
        store.stage(f"shards/mcap/{name}", scratch / "shards/mcap" / name)
        (scratch / key).parent.mkdir(parents=True, exist_ok=True)
        argv = [binary(spec), "-q", "convert", f"shards/mcap/{name}", "--out", key, "--jobs", str(spec.jobs_per_task)]
        return argv + list(spec.convert_flags)

    return run_step(spec, store, f"convert-{name}", key, command)


def merge_task(spec: Spec, store, *_converted: dict) -> dict:
    def command(scratch: Path) -> list[str]:
        inputs = [f"shards/dataset/{shard_name(i, spec.shards)}" for i in range(spec.shards)]
        for key in inputs:
            store.stage(key, scratch / key)
        return [binary(spec), "-q", "merge", *inputs, "--out", "dataset"]

    return run_step(spec, store, "merge", "dataset", command)


# ---------------------------------------------------------------------------------------------------------------
# The driver: submits the task graph, reports progress, prints where the dataset is.

AWS_ENV = (
    "AWS_ACCESS_KEY_ID",
    "AWS_SECRET_ACCESS_KEY",
    "AWS_SESSION_TOKEN",
    "AWS_REGION",
    "AWS_DEFAULT_REGION",
    "AWS_ENDPOINT_URL",
    "AWS_ENDPOINT_URL_S3",
    "AWS_PROFILE",
    "AWS_CA_BUNDLE",
)


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="ray_farm.py",
        description=__doc__.split("\n\n")[0],
        epilog="Flags after `--` are passed to every `snakefarm convert` (e.g. -- --horizons 1,5 --profile hf).",
    )
    p.add_argument("--address", required=True, help="The Ray cluster, HOST:PORT of the head (or ray://HOST:PORT).")
    p.add_argument("--episodes", type=int, required=True, help="Episodes in the whole run.")
    p.add_argument("--frames-per-episode", type=int, required=True, help="Camera frames per episode.")
    p.add_argument("--shards", type=int, required=True, help="Number of generate (and convert) tasks.")
    p.add_argument("--seed", type=int, required=True, help="The run seed (as `snakefarm generate --seed`).")
    p.add_argument("--out", required=True, help="A directory every node mounts, or s3://bucket/prefix.")
    p.add_argument("--bin", help="Path of the snakefarm binary on every node. Default: `snakefarm` on PATH.")
    p.add_argument(
        "--ship-bin",
        metavar="PATH",
        help="Ship this binary with the job (Ray runtime_env working_dir) instead of finding it on the nodes.",
    )
    p.add_argument("--preset", choices=["quick", "paper"], help="`snakefarm generate --preset`.")
    p.add_argument("--config", help="A generate TOML config (read here and shipped to the tasks).")
    p.add_argument("--width", type=int, help="Camera image width in pixels.")
    p.add_argument("--height", type=int, help="Camera image height in pixels.")
    p.add_argument("--links", type=int, help="Number of links of the snake.")
    p.add_argument("--image-encoding", choices=["raw", "png"], help="How camera frames are stored.")
    p.add_argument(
        "--jobs-per-task", type=int, default=1, help="CPUs each task asks of Ray and `--jobs` of its binary (1)."
    )
    p.add_argument(
        "--max-retries",
        type=int,
        default=3,
        help="Retries of a task after a lost worker or a failed binary (Ray max_retries, retry_exceptions) (3).",
    )
    p.add_argument("--endpoint-url", help="S3 endpoint of an S3-compatible server. Default: $AWS_ENDPOINT_URL.")
    p.add_argument(
        "--scratch", help="With s3:// output: the node-local directory for per-attempt scratch. Default: $TMPDIR."
    )
    p.add_argument(
        "--no-forward-aws-env",
        action="store_true",
        help="Do not pass the driver's AWS_* variables to the tasks (the nodes have their own credentials).",
    )
    # Test hooks (the fault test): the first attempt of STEP:SHARD writes its raylet's PID and waits.
    p.add_argument("--test-hold", help=argparse.SUPPRESS)
    p.add_argument("--test-pid-dir", help=argparse.SUPPRESS)
    ours, convert_flags = (argv[: argv.index("--")], argv[argv.index("--") + 1 :]) if "--" in argv else (argv, [])
    args = p.parse_args(ours)
    args.convert_flags = convert_flags
    for name in ("episodes", "frames_per_episode", "shards", "jobs_per_task"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.shards > args.episodes:
        p.error(f"--shards {args.shards} is more than --episodes {args.episodes}: some shards would be empty")
    if args.max_retries < 0:
        p.error("--max-retries must be 0 or more")
    if args.test_hold:
        step, shard, seconds = args.test_hold.split(":")
        args.test_hold = (step, int(shard), float(seconds))
    return args


def spec_from_args(args: argparse.Namespace) -> Spec:
    gen_flags: list[str] = []
    for flag in ("preset", "width", "height", "links", "image_encoding"):
        value = getattr(args, flag)
        if value is not None:
            gen_flags += [f"--{flag.replace('_', '-')}", str(value)]
    config_toml = Path(args.config).read_text() if args.config else None
    return Spec(
        bin=args.bin,
        ship_bin=args.ship_bin is not None,
        episodes=args.episodes,
        frames_per_episode=args.frames_per_episode,
        shards=args.shards,
        seed=args.seed,
        jobs_per_task=args.jobs_per_task,
        generate_flags=tuple(gen_flags),
        config_toml=config_toml,
        convert_flags=tuple(args.convert_flags),
        test_hold=args.test_hold,
        test_pid_dir=args.test_pid_dir,
    )


def say(text: str) -> None:
    print(f"ray_farm: {text}", file=sys.stderr, flush=True)


def failure_of(err: BaseException, store, step: str) -> tuple[str, str]:
    """(what happened, the log of the last attempt) for a task that did not finish."""
    if isinstance(err, StepFailed):
        if err.step != step:
            return f"not run: {err.step} failed", err.log_url
        return err.reason, err.log_url
    logs = store.list_keys(f"_logs/{step}.attempt-")
    log = store.url(logs[-1]) if logs else "(no attempt started)"
    return f"{type(err).__name__}: {str(err).strip().splitlines()[0] if str(err).strip() else ''}", log


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    endpoint = args.endpoint_url or os.environ.get("AWS_ENDPOINT_URL")
    try:
        store = open_store(args.out, endpoint, args.scratch)
        store.prepare()
        spec = spec_from_args(args)
    except (StoreError, OSError) as err:
        say(f"error: {err}")
        return 2
    identity = spec.identity()
    if not store.create_if_absent("_run.json", dumps(identity)):
        existing = json.loads(store.read_text("_run.json"))
        if existing != identity:
            say(f"error: {store.url('_run.json')} is a different run (its settings: {json.dumps(existing)})")
            return 2

    import ray

    runtime_env: dict = {}
    if not args.no_forward_aws_env:
        env = {k: os.environ[k] for k in AWS_ENV if k in os.environ}
        if endpoint:
            env["AWS_ENDPOINT_URL"] = endpoint
        if env:
            runtime_env["env_vars"] = env
    ship_dir = None
    if args.ship_bin:
        ship_dir = tempfile.mkdtemp(prefix="ray_farm-bin.")
        shutil.copy2(args.ship_bin, Path(ship_dir, "snakefarm"))
        runtime_env["working_dir"] = ship_dir
    # stdout carries the dataset's URL only: Ray prints the tasks' output and its own notes (a retry, a lost
    # node) on the driver's stdout, so fd 1 goes to stderr while the run lasts and the URL to the saved stdout.
    sys.stdout.flush()
    stdout = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    try:
        ray.init(address=args.address, runtime_env=runtime_env or None, log_to_driver=True)
    finally:
        if ship_dir:
            shutil.rmtree(ship_dir, ignore_errors=True)  # uploaded by init

    opts = {"num_cpus": args.jobs_per_task, "max_retries": args.max_retries, "retry_exceptions": True}
    gen = ray.remote(**opts)(generate_task)
    conv = ray.remote(**opts)(convert_task)
    mrg = ray.remote(**opts)(merge_task)
    started = time.monotonic()
    pending: dict = {}
    conv_refs = []
    for i in range(spec.shards):
        name = shard_name(i, spec.shards)
        g = gen.options(name=f"generate-{name}").remote(spec, store, i)
        c = conv.options(name=f"convert-{name}").remote(spec, store, i, g)
        pending[g] = f"generate-{name}"
        pending[c] = f"convert-{name}"
        conv_refs.append(c)
    m = mrg.options(name="merge").remote(spec, store, *conv_refs)
    pending[m] = "merge"
    total = len(pending)
    done = 0
    failed: list[tuple[str, str, str]] = []
    dropped = False
    say(f"{total} tasks: {spec.shards} generate, {spec.shards} convert, 1 merge → {store.url('dataset')}")
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1, timeout=30)
        if not ready:
            say(f"{done}/{total} done, {len(failed)} failed, waiting for {', '.join(sorted(pending.values())[:4])}…")
            continue
        for ref in ready:
            step = pending.pop(ref)
            try:
                marker = ray.get(ref)
            except Exception as err:  # a task that failed after its retries, or one whose input failed
                what, log = failure_of(err, store, step)
                failed.append((step, what, log))
                say(f"{done}/{total} done; FAILED {step}: {what}; log: {log}")
                continue
            done += 1
            dropped |= marker.get("exit_code") == 3
            how = "skipped (marker from an earlier run)" if marker.get("skipped") else f"attempt {marker['attempt']}"
            say(f"{done}/{total} done: {step} ({how}, {len(marker['files'])} files)")
    seconds = time.monotonic() - started
    if failed:
        say(f"{len(failed)}/{total} tasks failed after {seconds:.1f} s; rerun the same command to finish them:")
        for step, what, log in failed:
            say(f"  {step}: {what}; log: {log}")
        return 1
    url = store.url("dataset")
    say(f"{done}/{total} done in {seconds:.1f} s; the dataset is at {url}")
    print(url, file=stdout, flush=True)
    return 3 if dropped else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
