"""Our MCAP files read by the real clients: the Python `mcap` reader with `mcap-protobuf-support` decodes every
message; schema names are the Foxglove ones; images have the configured size."""
import json

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

EXPECTED_SCHEMAS = {
    "/camera/image": "foxglove.RawImage",
    "/snake/head_pose": "foxglove.PoseInFrame",
    "/snake/link_poses": "foxglove.PosesInFrame",
    "/snake/joint_states": "foxglove.JointStates",
    "/snake/command": "snakefarm.GaitCommand",
}


def generate(snakefarm, out, *extra):
    snakefarm("generate", "--out", out, "--episodes", "2", "--frames-per-episode", "25",
              "--width", "96", "--height", "64", "--seed", "11", "-q", *extra)
    return sorted(out.glob("episode-*.mcap"))


def decode_all(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        messages = [(channel.topic, message.log_time, decoded)
                    for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False)]
        metadata = list(reader.iter_metadata())
    return summary, schemas, messages, metadata


def test_every_message_decodes_with_foxglove_schemas(snakefarm, tmp_path):
    files = generate(snakefarm, tmp_path / "raw")
    assert [p.name for p in files] == ["episode-000000.mcap", "episode-000001.mcap"]
    for path in files:
        summary, schemas, messages, metadata = decode_all(path)
        assert schemas == EXPECTED_SCHEMAS
        assert summary.statistics.message_count == 25 * 5 == len(messages)
        by_topic = {}
        for topic, log_time, decoded in messages:
            by_topic.setdefault(topic, []).append((log_time, decoded))
        assert all(len(v) == 25 for v in by_topic.values())
        for log_time, image in by_topic["/camera/image"]:
            assert (image.width, image.height, image.encoding, image.step) == (96, 64, "rgb8", 96 * 3)
            assert len(image.data) == 96 * 64 * 3
            assert image.timestamp.seconds * 10**9 + image.timestamp.nanos == log_time
        times = [t for t, _ in by_topic["/snake/head_pose"]]
        assert times == [i * 50_000_000 for i in range(25)]
        links = by_topic["/snake/link_poses"][0][1]
        head = by_topic["/snake/head_pose"][0][1]
        assert links.poses[0].position.x == head.pose.position.x
        joints = by_topic["/snake/joint_states"][0][1]
        assert len(joints.joints) == len(links.poses) - 1
        command = by_topic["/snake/command"][0][1]
        assert command.amplitude_rad > 0
        (meta,) = metadata
        assert meta.name == "snakefarm.episode"
        config = json.loads(meta.metadata["config"])
        assert config["seed"] == 11 and config["frames_per_episode"] == 25
        assert meta.metadata["episode_index"] == str(int(path.stem.split("-")[1]))


def test_png_frames_decode_to_the_configured_size(snakefarm, tmp_path):
    from io import BytesIO

    from PIL import Image

    files = generate(snakefarm, tmp_path / "png", "--image-encoding", "png")
    _, schemas, messages, _ = decode_all(files[0])
    assert schemas["/camera/image"] == "foxglove.CompressedImage"
    images = [m for topic, _, m in messages if topic == "/camera/image"]
    assert len(images) == 25
    for msg in images:
        assert msg.format == "png"
        assert Image.open(BytesIO(msg.data)).size == (96, 64)
