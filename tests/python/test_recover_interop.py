"""Interop: the file `snakefarm recover` writes (intact chunks copied as they are, message indexes, chunk indexes
and summary rebuilt) is read by the Python `mcap` reader, through the index and streamed, CRCs checked."""
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap.stream_reader import StreamReader

N = 400


def test_recovered_file_reads_in_python_indexed_and_streamed(snakefarm, tmp_path):
    src = tmp_path / "src.mcap"
    with open(src, "wb") as f:
        w = Writer(f, chunk_size=1024)
        w.start(profile="", library="python-test")
        ch = w.register_channel(topic="/n", message_encoding="json", schema_id=0)
        for i in range(N):
            w.add_message(channel_id=ch, log_time=i, publish_time=i, sequence=i, data=b'{"i":%d}' % i)
        w.finish()
    data = bytearray(src.read_bytes())
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    # Flip a byte in the middle of the fourth chunk: that chunk is dropped, the others are copied.
    bad = chunks[3]
    data[bad.chunk_start_offset + bad.chunk_length // 2] ^= 0x55
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    out = tmp_path / "rec.mcap"
    res = snakefarm("recover", damaged, "-o", out, "--json", check=False)
    assert res.returncode == 3, res.stderr
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        indexed = [m.log_time for _, _, m in reader.iter_messages()]
    assert summary.statistics.message_count == len(indexed) == N - (bad.message_end_time - bad.message_start_time + 1)
    assert len(summary.chunk_indexes) == len(chunks) - 1
    with open(out, "rb") as f:
        streamed = [r.log_time for r in StreamReader(f, validate_crcs=True).records if type(r).__name__ == "Message"]
    assert streamed == indexed == [i for i in range(N) if not bad.message_start_time <= i <= bad.message_end_time]
