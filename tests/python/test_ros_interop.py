"""ROS interop: `snakefarm cat` decodes ROS 2 (CDR, `ros2msg` and `ros2idl` schemas) and ROS 1 messages to the
values the Python decoders give, message by message: `mcap-ros2-support` for every rosbag2 sample in
`tests/fixtures/ros2/`, and `rosbags` (an independent encoder and decoder) for sensor fixtures it writes here
(images with row padding, compressed images, joint states, TF, odometry, poses; big-endian CDR; an IDL schema;
ROS 1)."""
import base64
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2 import _dynamic

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = ROOT / "tests" / "fixtures" / "ros2"
SAMPLES = sorted(p for p in FIXTURES.rglob("*.mcap") if "wrong_rmw" not in p.parts[-2])

SERVICE_EVENT_INFO = """uint8 event_type
builtin_interfaces/Time stamp
char[16] client_gid
int64 sequence_number
"""


def lines(snakefarm, *args, check=True):
    proc = snakefarm("-q", "cat", *args, check=check)
    return proc, [json.loads(l) for l in proc.stdout.splitlines()]


# --- the mcap-ros2-support oracle ------------------------------------------------------------------------


def msg_schema_text(name, text):
    """The schema text mcap-ros2-support can take: a service event's `.srv` becomes the layout rosbag2 writes
    (`service_msgs/ServiceEventInfo info`, `X_Request[<=1] request`, `X_Response[<=1] response`)."""
    if "/srv/" not in name:
        return name, text
    pkg, _, event = name.split("/")
    # rosidl's parser takes no `_` in type names: the oracle's types are renamed, their fields are not.
    base = event.removesuffix("_Event").replace("_", "")
    event = base + "Event"
    sections = text.split("\n" + "=" * 80 + "\n")
    request, response = sections[0].split("\n---\n")
    parts = [
        f"service_msgs/ServiceEventInfo info\n{pkg}/{base}Request[<=1] request\n{pkg}/{base}Response[<=1] response\n",
        f"MSG: service_msgs/ServiceEventInfo\n{SERVICE_EVENT_INFO}",
        f"MSG: {pkg}/{base}Request\n{request}\n",
        f"MSG: {pkg}/{base}Response\n{response}\n",
        *sections[1:],
    ]
    return f"{pkg}/msg/{event}", ("\n" + "=" * 80 + "\n").join(parts)


def specs_of(name, text):
    """Message specifications by type, to know which fields are `char` (mcap-ros2-support reads them as int8,
    ROS 2 defines them as uint8, as rosbags and snakefarm do)."""
    specs = {}
    _dynamic._for_each_msgdef(name, text, lambda _full, _short, spec: specs.__setitem__(str(spec.base_type), spec))
    return specs


def jsonish(v, specs=None):
    """A decoded value as the JSON snakefarm prints: bytes as base64, non-finite floats as strings."""
    if hasattr(v, "__slots__") and hasattr(v, "_type"):
        spec = specs.get(v._type) if specs else None
        out = {}
        for k in v.__slots__:
            x = jsonish(getattr(v, k), specs)
            field = next((f for f in spec.fields if f.name == k), None) if spec else None
            if field is not None and field.type.type == "char":
                x = [c & 0xFF for c in x] if isinstance(x, list) else x & 0xFF
            out[k] = x
        return out
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: jsonish(getattr(v, f.name), specs) for f in dataclasses.fields(v) if not f.name.startswith("__")}
    if isinstance(v, (bytes, bytearray, memoryview)):
        return base64.b64encode(bytes(v)).decode()
    if isinstance(v, np.ndarray):
        if v.dtype == np.uint8:
            return base64.b64encode(v.tobytes()).decode()
        return [jsonish(x, specs) for x in v.tolist()]
    if isinstance(v, (list, tuple)):
        return [jsonish(x, specs) for x in v]
    if isinstance(v, np.generic):
        return jsonish(v.item(), specs)
    if isinstance(v, float):
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "Infinity" if v > 0 else "-Infinity"
    return v


def mcap_ros2_messages(path):
    """Every message of `path` in file order, decoded by mcap-ros2-support."""
    out = []
    with open(path, "rb") as f:
        reader = make_reader(f)
        decoders = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            if schema.id not in decoders:
                name, text = msg_schema_text(schema.name, schema.data.decode())
                decoders[schema.id] = (_dynamic.generate_dynamic(name, text)[name], specs_of(name, text))
            decode, specs = decoders[schema.id]
            out.append((channel.topic, message.log_time, jsonish(decode(message.data), specs)))
    return out


@pytest.mark.parametrize("path", SAMPLES, ids=lambda p: str(p.relative_to(FIXTURES)))
def test_cat_decodes_every_rosbag2_sample_like_mcap_ros2_support(snakefarm, path):
    proc, got = lines(snakefarm, path)
    assert proc.returncode == 0, proc.stderr
    expected = mcap_ros2_messages(path)
    assert len(got) == len(expected) > 0
    for line, (topic, log_time, message) in zip(got, expected):
        assert (line["topic"], line["log_time_ns"]) == (topic, log_time)
        assert "decode_error" not in line, line["decode_error"]
        assert line["message"] == message, f"{topic} at {log_time}"


def test_the_samples_cover_what_the_issue_lists(snakefarm):
    by_schema = {}
    for path in SAMPLES:
        for line in lines(snakefarm, path)[1]:
            by_schema.setdefault(line["schema"], line["message"])
    assert by_schema["test_msgs/msg/Empty"] == {}
    assert by_schema["test_msgs/BasicTypes"]["uint64_value"] >= 0
    arrays = by_schema["test_msgs/msg/Arrays"]
    assert len(arrays["basic_types_values"]) == 3 and len(arrays["string_values"]) == 3
    assert base64.b64decode(arrays["uint8_values_default"]) == bytes([0, 1, 255])
    event = by_schema["example_interfaces/srv/AddTwoInts_Event"]
    assert set(event) == {"info", "request", "response"}
    assert len(event["request"]) + len(event["response"]) == 1
    assert isinstance(by_schema["rcl_interfaces/msg/ParameterEvent"]["new_parameters"], list)


def test_the_wrong_message_encoding_is_refused_with_a_clear_message(snakefarm):
    path = FIXTURES / "wrong_rmw_test" / "wrong_rmw_test_0.mcap"
    proc, got = lines(snakefarm, path, check=False)
    assert proc.returncode == 3
    assert got and all("message" not in l and "wrong_format" in l["decode_error"] for l in got)
    assert all(base64.b64decode(l["message_base64"]) for l in got)
    # One warning per channel, naming the topic.
    warnings = [l for l in proc.stderr.splitlines() if "could not be decoded" in l]
    assert len(warnings) == 2 and any("/array_topic" in w for w in warnings), proc.stderr
    # mcap-ros2-support refuses it too.
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        schema, channel, _ = next(make_reader(f).iter_messages())
    assert DecoderFactory().decoder_for(channel.message_encoding, schema) is None


def test_topics_and_time_range_filter_ros_messages(snakefarm):
    path = FIXTURES / "cdr_test" / "cdr_test_0.mcap"
    everything = lines(snakefarm, path)[1]
    times = sorted(l["log_time_ns"] for l in everything)
    start, end = times[1], times[-1]
    got = lines(snakefarm, "--topics", "/array_topic", "--start", start, "--end", end, path)[1]
    want = [l for l in everything if l["topic"] == "/array_topic" and start <= l["log_time_ns"] < end]
    assert got == want and got


def test_a_truncated_message_is_a_warning_and_the_rest_is_printed(snakefarm, tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "cut.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        s = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        c = w.register_channel("/chatter", "cdr", s)
        good = b"\x00\x01\x00\x00\x03\x00\x00\x00hi\x00"
        for i, data in enumerate([good, good[:7], good]):
            w.add_message(c, log_time=i, data=data, publish_time=i)
        w.finish()
    proc, got = lines(snakefarm, path, check=False)
    assert proc.returncode == 3
    assert [l.get("message") for l in got] == [{"data": "hi"}, None, {"data": "hi"}]
    assert "byte 4" in got[1]["decode_error"], got[1]["decode_error"]
    assert sum("could not be decoded" in l for l in proc.stderr.splitlines()) == 1
    doctor = snakefarm("-q", "doctor", "--decode", "--json", path, check=False)
    assert doctor.returncode == 1
    problems = [p for p in json.loads(doctor.stdout)["problems"] if p["check"] == "decode"]
    assert len(problems) == 1 and "1 of 3 messages" in problems[0]["message"], problems
    assert "byte 4" in problems[0]["message"]
    assert snakefarm("-q", "doctor", "--decode", FIXTURES / "talker" / "talker.mcap").returncode == 0


# --- fixtures written by rosbags -----------------------------------------------------------------------------


def typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def sensor_messages(ts):
    """(topic, type, message) of every sensor type the issue names, a few of each."""
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    Vector3, Quaternion, Point = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Point"]
    Pose = T["geometry_msgs/msg/Pose"]
    rng = np.random.default_rng(7)
    out = []
    for i in range(3):
        header = lambda frame: Header(stamp=Time(sec=100 + i, nanosec=5 * i + 1), frame_id=frame)
        quat = Quaternion(x=0.0, y=0.0, z=math.sin(i / 2), w=math.cos(i / 2))
        # rgb8, 5 pixels of 3 bytes = 15, rows padded to 16.
        image = T["sensor_msgs/msg/Image"](
            header=header("camera"), height=4, width=5, encoding="rgb8", is_bigendian=0, step=16,
            data=rng.integers(0, 256, 64, dtype=np.uint8),
        )
        out.append(("/camera/image_raw", "sensor_msgs/msg/Image", image))
        png = b"\x89PNG\r\n\x1a\n" + bytes(rng.integers(0, 256, 40, dtype=np.uint8))
        out.append(("/camera/compressed", "sensor_msgs/msg/CompressedImage",
                    T["sensor_msgs/msg/CompressedImage"](header=header("camera"), format="png",
                                                         data=np.frombuffer(png, dtype=np.uint8))))
        out.append(("/joint_states", "sensor_msgs/msg/JointState", T["sensor_msgs/msg/JointState"](
            header=header(""), name=["joint_0", "joint_1", "joint_2"],
            position=rng.normal(size=3), velocity=rng.normal(size=3), effort=np.array([], dtype=np.float64))))
        transform = T["geometry_msgs/msg/TransformStamped"](
            header=header("world"), child_frame_id=f"link_{i}",
            transform=T["geometry_msgs/msg/Transform"](translation=Vector3(x=1.0 * i, y=-0.5, z=1e-9), rotation=quat))
        out.append(("/tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[transform, transform])))
        pose = Pose(position=Point(x=0.1 * i, y=float("inf") if i == 2 else 2.0, z=-3.0), orientation=quat)
        out.append(("/odom", "nav_msgs/msg/Odometry", T["nav_msgs/msg/Odometry"](
            header=header("odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=rng.normal(size=36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=Vector3(x=1.0, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.3)),
                covariance=np.zeros(36)))))
        out.append(("/pose", "geometry_msgs/msg/PoseStamped", T["geometry_msgs/msg/PoseStamped"](header=header("map"), pose=pose)))
    return out


def write_bag(path, messages, ts, little_endian=True, msgdefs=None):
    from rosbags.rosbag2 import StoragePlugin, Writer

    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conns = {}
        for i, (topic, typ, msg) in enumerate(messages):
            if topic not in conns:
                extra = {}
                if msgdefs and typ in msgdefs:
                    extra = {"msgdef": msgdefs[typ], "rihs01": ts.hash_rihs01(typ)}
                conns[topic] = w.add_connection(topic, typ, typestore=ts, **extra)
            w.write(conns[topic], 1_000 + i, ts.serialize_cdr(msg, typ, little_endian=little_endian))
    return next(Path(path).glob("*.mcap"))


def rosbags_messages(bag):
    """Every message of a rosbag2 bag, decoded by rosbags from the definitions in the bag, by (topic, time)."""
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(bag)]) as reader:
        return {(c.topic, t): jsonish(reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()}


def assert_cat_matches(snakefarm, mcap_path, expected):
    proc, got = lines(snakefarm, mcap_path)
    assert proc.returncode == 0, proc.stderr
    assert len(got) == len(expected)
    for line in got:
        assert "decode_error" not in line, line["decode_error"]
        assert line["message"] == expected[(line["topic"], line["log_time_ns"])], line["topic"]
    return got


@pytest.mark.parametrize("little_endian", [True, False], ids=["cdr_le", "cdr_be"])
def test_sensor_fixtures_written_by_rosbags_decode_like_rosbags(snakefarm, tmp_path, little_endian):
    ts = typestore()
    messages = sensor_messages(ts)
    mcap_path = write_bag(tmp_path / "bag", messages, ts, little_endian=little_endian)
    with open(mcap_path, "rb") as f:
        assert next(make_reader(f).iter_messages())[2].data[1] == int(little_endian)
    got = assert_cat_matches(snakefarm, mcap_path, rosbags_messages(tmp_path / "bag"))
    # And like mcap-ros2-support, which reads the same ros2msg schemas.
    ours = [(l["topic"], l["log_time_ns"], l["message"]) for l in got]
    assert ours == mcap_ros2_messages(mcap_path)
    image = next(l["message"] for l in got if l["topic"] == "/camera/image_raw")
    assert (image["step"], len(base64.b64decode(image["data"]))) == (16, 64)
    assert image["header"]["stamp"] == {"sec": 100, "nanosec": 1}


# rosidl_adapter's IDL for geometry_msgs/msg/PoseStamped and its dependencies, as rosbag2 stores it, less the
# `#include` lines, which rosbags' IDL parser does not take (snakefarm's unit tests cover them).
POSE_STAMPED_IDL = "\n".join([
    "=" * 80, "IDL: geometry_msgs/msg/PoseStamped",
    "// generated from rosidl_adapter/resource/msg.idl.em",
    "",
    "module geometry_msgs {", "  module msg {",
    '    @verbatim (language="comment", text=', '      "A Pose with reference coordinate frame and timestamp")',
    "    struct PoseStamped {", "      std_msgs::msg::Header header;", "      geometry_msgs::msg::Pose pose;", "    };",
    "  };", "};",
    "=" * 80, "IDL: geometry_msgs/msg/Pose",
    "module geometry_msgs {", "  module msg {", "    struct Pose {",
    "      geometry_msgs::msg::Point position;", "      geometry_msgs::msg::Quaternion orientation;", "    };", "  };", "};",
    "=" * 80, "IDL: geometry_msgs/msg/Point",
    "module geometry_msgs {", "  module msg {", "    struct Point {", "      double x;", "      double y;", "      double z;",
    "    };", "  };", "};",
    "=" * 80, "IDL: geometry_msgs/msg/Quaternion",
    "module geometry_msgs {", "  module msg {", "    struct Quaternion {",
    "      @default (value=0.0)", "      double x;", "      @default (value=0.0)", "      double y;",
    "      @default (value=0.0)", "      double z;", "      @default (value=1.0)", "      double w;", "    };", "  };", "};",
    "=" * 80, "IDL: std_msgs/msg/Header",
    "module std_msgs {", "  module msg {", "    struct Header {", "      builtin_interfaces::msg::Time stamp;",
    "      string frame_id;", "    };", "  };", "};",
    "=" * 80, "IDL: builtin_interfaces/msg/Time",
    "module builtin_interfaces {", "  module msg {", "    module Time_Constants {", "      const int32 MAX = 2147483647;", "    };",
    "    struct Time {", "      int32 sec;", "      uint32 nanosec;", "    };", "  };", "};", "",
])


def test_an_idl_schema_decodes_like_rosbags(snakefarm, tmp_path):
    ts = typestore()
    poses = [m for m in sensor_messages(ts) if m[0] == "/pose"]
    mcap_path = write_bag(tmp_path / "bag", poses, ts, msgdefs={"geometry_msgs/msg/PoseStamped": POSE_STAMPED_IDL})
    with open(mcap_path, "rb") as f:
        schema = next(iter(make_reader(f).get_summary().schemas.values()))
    assert schema.encoding == "ros2idl"
    assert_cat_matches(snakefarm, mcap_path, rosbags_messages(tmp_path / "bag"))


def test_ros1_messages_decode_like_rosbags(snakefarm, tmp_path):
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types
    header = T["std_msgs/msg/Header"](seq=7, stamp=T["builtin_interfaces/msg/Time"](sec=12, nanosec=34), frame_id="odom")
    joints = T["sensor_msgs/msg/JointState"](header=header, name=["a", "b"], position=np.array([0.5, -1.0]),
                                            velocity=np.array([]), effort=np.array([1e300]))
    image = T["sensor_msgs/msg/Image"](header=header, height=1, width=3, encoding="mono8", is_bigendian=0, step=4,
                                       data=np.array([1, 2, 3, 0], dtype=np.uint8))
    path = tmp_path / "ros1.mcap"
    expected = {}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros1", "test")
        for i, (topic, typ, msg) in enumerate([("/joints", "sensor_msgs/msg/JointState", joints),
                                               ("/image", "sensor_msgs/msg/Image", image)]):
            text, _ = ts.generate_msgdef(typ, ros_version=1)
            name = typ.replace("/msg/", "/")
            s = w.register_schema(name, "ros1msg", text.encode())
            c = w.register_channel(topic, "ros1", s)
            data = bytes(ts.serialize_ros1(msg, typ))
            w.add_message(c, log_time=i, data=data, publish_time=i)
            expected[(topic, i)] = jsonish(ts.deserialize_ros1(data, typ))
        w.finish()
    got = assert_cat_matches(snakefarm, path, expected)
    assert got[0]["message"]["header"] == {"seq": 7, "stamp": {"sec": 12, "nanosec": 34}, "frame_id": "odom"}


def test_inspect_describes_a_rosbag2_bag_split_over_files(snakefarm, tmp_path):
    bag = tmp_path / "multiple_files"
    bag.mkdir()
    files, counts = [], []
    for p in sorted((FIXTURES / "multiple_files").glob("*.mcap")):
        (bag / p.name).write_bytes(p.read_bytes())
        with open(p, "rb") as f:
            counts.append(make_reader(f).get_summary().statistics.message_count)
        files.append(p.name)
    entries = "".join(f"    - path: {n}\n      message_count: {c}\n" for n, c in zip(files, counts))
    (bag / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n"
        f"  duration:\n    nanoseconds: 1\n  starting_time:\n    nanoseconds_since_epoch: 2\n  message_count: {sum(counts)}\n"
        "  topics_with_message_count:\n    - topic_metadata:\n        name: /chatter\n        type: std_msgs/msg/String\n"
        f"        serialization_format: cdr\n        offered_qos_profiles: \"\"\n      message_count: {sum(counts)}\n"
        f"  relative_file_paths:\n" + "".join(f"    - {n}\n" for n in files) + f"  files:\n{entries}  ros_distro: jazzy\n")
    report = json.loads(snakefarm("-q", "inspect", "--json", bag).stdout)
    (b,) = report["bags"]
    assert b["messages_in_files"] == b["message_count"] == sum(counts) == 3177
    assert [f["path"] for f in b["files"]] == files
    assert b["topics"] == [{"name": "/chatter", "type_name": "std_msgs/msg/String", "serialization_format": "cdr",
                            "message_count": 3177, "messages_in_files": 3177}]
    assert b["problems"] == [] and b["ros_distro"] == "jazzy"
    assert all(f["profile"] == "ros2" for f in report["files"])
    assert {c["schema_encoding"] for f in report["files"] for c in f["channels"]} == {"ros2msg"}
    text = snakefarm("-q", "inspect", bag).stdout
    assert "rosbag2:" in text and "std_msgs/msg/String (cdr)" in text
    # A description that disagrees with the files is reported.
    (bag / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace(f"message_count: {counts[1]}", "message_count: 1"))
    (b,) = json.loads(snakefarm("-q", "inspect", "--json", bag).stdout)["bags"]
    assert any("says 1 messages" in p for p in b["problems"]), b["problems"]
