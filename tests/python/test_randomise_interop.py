"""A randomised run converted, read by the real clients: pyarrow and DuckDB read the typed `rand.*` columns of
`meta/episodes`, each equal to the value the Python `mcap` reader finds in that episode's `snakefarm.episode`
metadata (uint64 colours, float64 physics, string words), null where an episode drew fewer distractors; and
each camera of the run is its own image column in every data file."""
import json

import duckdb
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


@pytest.fixture(scope="module")
def randomised(snakefarm, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rand")
    snakefarm("generate", "--out", tmp / "runs", "--episodes", "4", "--frames-per-episode", "6",
              "--width", "32", "--height", "32", "--seed", "11", "--randomise", "all",
              "--cameras", "overhead,oblique", "-q")
    snakefarm("convert", tmp / "runs", "--out", tmp / "ds", "--validation-fraction", "0.3", "-q")
    return tmp / "runs", tmp / "ds"


def drawn_of(path):
    with open(path, "rb") as f:
        (meta,) = [m for m in make_reader(f).iter_metadata() if m.name == "snakefarm.episode"]
    return {k: v for k, v in meta.metadata.items() if k.startswith("rand.")}


def test_rand_columns_equal_the_recorded_values(randomised):
    runs, ds = randomised
    table = pq.read_table(ds / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    rand = [f for f in table.schema if f.name.startswith("rand.")]
    assert rand, table.schema
    types = {f.name: f.type for f in rand}
    assert types["rand.appearance.floor_r"] == pa.uint64()
    assert types["rand.physics.link_mass_kg"] == pa.float64()
    assert types["rand.appearance.texture"] == pa.string()
    assert types["rand.camera.oblique.pitch_rad"] == pa.float64()
    rows = table.to_pylist()
    assert len(rows) == 4
    for row in rows:
        drawn = drawn_of(runs / row["source"])
        for name in types:
            if name not in drawn:
                assert row[name] is None, name
                continue
            text = drawn[name]
            if types[name] == pa.uint64():
                assert row[name] == int(text), name
            elif types[name] == pa.float64():
                assert row[name] == float(text), name
            else:
                assert row[name] == text, name
        assert set(drawn) <= set(types)
    # Episodes differ in what they drew.
    assert len({r["rand.physics.link_mass_kg"] for r in rows}) == 4


def test_duckdb_reads_the_rand_columns(randomised):
    runs, ds = randomised
    path = ds / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    got = duckdb.sql(
        f"SELECT source, \"rand.physics.friction_normal_n_s_per_m\" AS mu, \"rand.scene.distractor_count\" AS n "
        f"FROM read_parquet('{path}') ORDER BY episode_index").fetchall()
    assert len(got) == 4
    for source, mu, n in got:
        drawn = drawn_of(runs / source)
        assert mu == float(drawn["rand.physics.friction_normal_n_s_per_m"])
        assert n == int(drawn["rand.scene.distractor_count"])


def test_each_camera_is_an_image_column(randomised):
    _, ds = randomised
    manifest = json.loads((ds / "manifest.json").read_text())
    assert [c["column"] for c in manifest["layout"]["cameras"]] == [
        "observation.images.oblique", "observation.images.overhead"]
    total = 0
    for f in manifest["files"]:
        t = pq.read_table(ds / f["path"])
        assert "observation.image" not in t.column_names
        for cam in ("observation.images.oblique", "observation.images.overhead"):
            assert t.column(cam).null_count == 0
            assert all(v["bytes"][:8] == b"\x89PNG\r\n\x1a\n" for v in t.column(cam).to_pylist())
        total += t.num_rows
    assert total == manifest["total_frames"] == 24


def test_noisy_episodes_uncompressed_chunks_read_by_the_mcap_reader(snakefarm, tmp_path):
    """Sensor noise makes frames incompressible, so such episodes store their chunks with compression "": the
    Python `mcap` reader reads every message of them, and each image is the frame that was rendered (its pixels
    noisy: far from a flat background)."""
    noise = tmp_path / "noise.toml"
    noise.write_text("[randomisation.appearance]\nnoise_std = [3.0, 4.0]\n")
    snakefarm("generate", "--out", tmp_path / "runs", "--episodes", "2", "--frames-per-episode", "30",
              "--preset", "randomised", "--config", noise, "-q")
    for path in sorted((tmp_path / "runs").glob("episode-*.mcap")):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            assert {c.compression for c in reader.get_summary().chunk_indexes} == {""}
            images = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/camera/image"])]
        assert len(images) == 30
        for image in images:
            assert (image.width, image.height, image.encoding) == (128, 128, "rgb8")
            data = image.data
            assert len(data) == 128 * 128 * 3
            # Noise: neighbouring bytes of one channel differ in most places.
            differ = sum(data[i] != data[i + 3] for i in range(0, len(data) - 3, 3))
            assert differ > len(data) // 6, differ
