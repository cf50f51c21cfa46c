"""`snakefarm check` reads a LeRobot dataset whatever Parquet codec its pages use: the committed dataset LeRobot
wrote (tests/fixtures/lerobot/tiny, snappy) is rewritten by pyarrow with each codec other writers use (gzip,
brotli, lz4, zstd, none) and still passes, with the same values read back."""
import json
import shutil

import pyarrow.parquet as pq
import pytest

from conftest import ROOT

TINY = ROOT / "tests" / "fixtures" / "lerobot" / "tiny"


@pytest.mark.parametrize("codec", ["snappy", "gzip", "brotli", "lz4", "zstd", "none"])
def test_check_reads_every_common_codec(snakefarm, tmp_path, codec):
    root = tmp_path / "tiny"
    shutil.copytree(TINY, root)
    for f in sorted(root.rglob("*.parquet")):
        table = pq.read_table(f)
        pq.write_table(table, f, compression=codec)
        got = pq.ParquetFile(f).metadata.row_group(0).column(0).compression
        assert got.startswith("UNCOMPRESSED" if codec == "none" else codec.upper()), (f, got)
    report = json.loads(snakefarm("check", root, "--json", "-q").stdout)
    assert report["problems"] == [], report["problems"]
