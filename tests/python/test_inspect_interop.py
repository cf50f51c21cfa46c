"""Interop: files written by the Python `mcap` writer (protobuf via mcap-protobuf-support, and a JSON channel)
are read correctly by `snakefarm inspect`, `doctor` and `cat`."""
import json
import os
import subprocess
from pathlib import Path

import pytest
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_protobuf.writer import Writer as ProtobufWriter

BIN = os.environ.get("SNAKEFARM_BIN", str(Path(__file__).resolve().parents[2] / "target/debug/snakefarm"))
N = 50


def run(*args):
    return subprocess.run([BIN, *map(str, args)], capture_output=True, text=True)


@pytest.fixture
def protobuf_file(tmp_path):
    path = tmp_path / "pb.mcap"
    with open(path, "wb") as f:
        w = ProtobufWriter(f)
        for i in range(N):
            msg = PoseInFrame(frame_id=f"world-{i}")
            msg.pose.position.x = float(i)
            w.write_message(topic="/pose", message=msg, log_time=1_000 + i, publish_time=1_000 + i, sequence=i)
        w.finish()
    return path


@pytest.fixture
def json_file(tmp_path):
    path = tmp_path / "json.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=512)
        w.start(profile="", library="python-test")
        sid = w.register_schema(name="Point", encoding="jsonschema", data=b'{"type":"object"}')
        cid = w.register_channel(topic="/points", message_encoding="json", schema_id=sid)
        for i in range(N):
            w.add_message(channel_id=cid, log_time=i * 10, publish_time=i * 10, sequence=i,
                          data=json.dumps({"x": i, "label": f"p{i}"}).encode())
        w.add_metadata(name="snakefarm.episode", data={"episode_uid": "py-ep0", "run_seed": "3"})
        w.finish()
    return path


def test_inspect_reads_the_python_protobuf_file(protobuf_file):
    out = run("inspect", "--json", protobuf_file)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["source"]["kind"] == "summary"
    assert r["message_count"] == N
    assert r["message_start_time_ns"] == 1_000 and r["message_end_time_ns"] == 1_000 + N - 1
    [ch] = r["channels"]
    assert ch["topic"] == "/pose" and ch["message_count"] == N
    assert ch["schema_name"] == "foxglove.PoseInFrame" and ch["schema_encoding"] == "protobuf"


def test_doctor_passes_python_files(protobuf_file, json_file):
    for p in (protobuf_file, json_file):
        out = run("doctor", "--json", p)
        assert out.returncode == 0, out.stdout + out.stderr
        assert json.loads(out.stdout)["error_count"] == 0


def test_cat_decodes_python_protobuf_through_the_embedded_descriptor(protobuf_file):
    out = run("cat", protobuf_file)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(l) for l in out.stdout.splitlines()]
    assert len(lines) == N
    assert lines[7]["message"]["frameId"] == "world-7"
    assert lines[7]["message"]["pose"]["position"]["x"] == 7.0
    assert lines[7]["sequence"] == 7 and lines[7]["log_time_ns"] == 1_007


def test_cat_passes_json_through_and_inspect_finds_the_episode(json_file):
    out = run("cat", "--topics", "/points", "--start", "100", "--end", "200", json_file)
    assert out.returncode == 0, out.stderr
    lines = [json.loads(l) for l in out.stdout.splitlines()]
    assert [l["message"]["x"] for l in lines] == list(range(10, 20))
    assert lines[0]["schema"] == "Point"
    r = json.loads(run("inspect", "--json", json_file).stdout)
    assert r["library"] == "python-test"
    assert r["episode"]["episode_uid"] == "py-ep0" and r["episode"]["run_seed"] == 3


def test_recover_of_a_truncated_python_file_keeps_a_prefix(json_file, tmp_path):
    data = json_file.read_bytes()
    with open(json_file, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 3
    chunk = chunks[len(chunks) // 2]
    cut = tmp_path / "cut.mcap"
    # Cut inside a middle chunk: every message of the chunks before it is kept.
    cut.write_bytes(data[: chunk.chunk_start_offset + chunk.chunk_length // 2])
    out = tmp_path / "rec.mcap"
    res = run("recover", cut, "-o", out, "--json")
    assert res.returncode == 3, res.stderr
    report = json.loads(res.stdout)
    assert 0 < report["kept"]["messages"] < N
    assert report["verified"] == report["kept"]
    lines = [json.loads(l) for l in run("cat", out).stdout.splitlines()]
    assert [l["message"]["x"] for l in lines] == list(range(report["kept"]["messages"]))
