//! Walker tests on hand-encoded payloads (the Python interop tests compare real files with the Python decoders).

use super::*;

/// A small CDR / ROS 1 encoder for the tests.
struct W {
    buf: Vec<u8>,
    big: bool,
    ros1: bool,
}

impl W {
    fn cdr(big: bool) -> W {
        W {
            buf: vec![0, u8::from(!big), 0, 0],
            big,
            ros1: false,
        }
    }

    fn ros1() -> W {
        W {
            buf: Vec::new(),
            big: false,
            ros1: true,
        }
    }

    fn align(&mut self, n: usize) -> &mut Self {
        if !self.ros1 {
            while !(self.buf.len() - 4).is_multiple_of(n) {
                self.buf.push(0);
            }
        }
        self
    }

    fn put<const N: usize>(&mut self, le: [u8; N], be: [u8; N]) -> &mut Self {
        self.align(N);
        self.buf.extend_from_slice(if self.big { &be } else { &le });
        self
    }

    fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    fn u32(&mut self, v: u32) -> &mut Self {
        self.put(v.to_le_bytes(), v.to_be_bytes())
    }

    fn i32(&mut self, v: i32) -> &mut Self {
        self.put(v.to_le_bytes(), v.to_be_bytes())
    }

    fn f64(&mut self, v: f64) -> &mut Self {
        self.put(v.to_le_bytes(), v.to_be_bytes())
    }

    fn f32(&mut self, v: f32) -> &mut Self {
        self.put(v.to_le_bytes(), v.to_be_bytes())
    }

    fn string(&mut self, s: &str) -> &mut Self {
        let nul = usize::from(!self.ros1);
        self.u32((s.len() + nul) as u32);
        self.buf.extend_from_slice(s.as_bytes());
        if nul == 1 {
            self.buf.push(0);
        }
        self
    }
}

fn json(codec: &Codec, data: &[u8]) -> String {
    let mut out = Vec::new();
    codec.write_json(data, &mut out).unwrap();
    String::from_utf8(out).unwrap()
}

const MIXED: &str = "uint8 a\nfloat64 b\nstring s\nint32[] xs\nuint8[] raw\nHeader header\nfloat32 f\n\
                     Point[2] points\n===\nMSG: p/Point\nfloat64 x\n";

fn mixed(w: &mut W) -> Vec<u8> {
    w.u8(7)
        .f64(-1.5)
        .string("hé\"")
        .u32(2)
        .i32(-1)
        .i32(3)
        .u32(3);
    w.buf.extend_from_slice(&[0, 1, 255]);
    w.i32(12)
        .u32(34)
        .string("map")
        .f32(0.1)
        .f64(1.0)
        .f64(f64::INFINITY);
    w.buf.clone()
}

const MIXED_JSON: &str = r#"{"a":7,"b":-1.5,"s":"hé\"","xs":[-1,3],"raw":"AAH/","header":{"stamp":{"sec":12,"nanosec":34},"frame_id":"map"},"f":0.10000000149011612,"points":[{"x":1.0},{"x":"Infinity"}]}"#;

#[test]
fn cdr_little_and_big_endian_decode_alike_with_alignment_from_the_header() {
    let codec = Codec::new("p/msg/Mixed", ROS2MSG, MIXED.as_bytes(), CDR).unwrap();
    let le = mixed(&mut W::cdr(false));
    let be = mixed(&mut W::cdr(true));
    assert_ne!(le, be);
    // `b` is aligned to 8 counted after the header: 1 byte, 7 of padding.
    assert_eq!(&le[4..13], &[7, 0, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(json(&codec, &le), MIXED_JSON);
    assert_eq!(json(&codec, &be), MIXED_JSON);
}

#[test]
fn values_and_field_paths() {
    let codec = Codec::new("p/msg/Mixed", ROS2MSG, MIXED.as_bytes(), CDR).unwrap();
    let v = codec.decode(&mixed(&mut W::cdr(false))).unwrap();
    let at = |p: &str| v.at(&codec.path(p).unwrap()).cloned();
    assert_eq!(at("header.frame_id"), Some(Value::String("map".into())));
    assert_eq!(at("header.stamp.sec"), Some(Value::Int(12)));
    assert_eq!(at("points.1.x"), Some(Value::Float64(f64::INFINITY)));
    assert_eq!(at("raw"), Some(Value::Bytes(vec![0, 1, 255])));
    assert_eq!(at("points.5.x"), None);
    assert!(codec.path("xs").unwrap().is_array);
    for bad in ["nope", "a.b", "points.x", "header.stamp.sec.x"] {
        assert!(
            matches!(codec.path(bad), Err(RosError::Path { .. })),
            "{bad}"
        );
    }
}

#[test]
fn joint_state_values_by_joint_name() {
    let text = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n\
                float64[] effort\n===\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
                ===\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
    let codec = Codec::new("sensor_msgs/msg/JointState", ROS2MSG, text.as_bytes(), CDR).unwrap();
    let mut w = W::cdr(false);
    w.i32(1).u32(2).string("");
    w.u32(2).string("elbow").string("wrist");
    w.u32(2).f64(0.25).f64(-0.5).u32(0).u32(0);
    let v = codec.decode(&w.buf).unwrap();
    let (names, position) = (codec.path("name").unwrap(), codec.path("position").unwrap());
    assert_eq!(v.joint(&names, &position, "wrist"), Some(-0.5));
    assert_eq!(v.joint(&names, &position, "elbow"), Some(0.25));
    assert_eq!(v.joint(&names, &position, "knee"), None);
    assert_eq!(
        json(&codec, &w.buf),
        r#"{"header":{"stamp":{"sec":1,"nanosec":2},"frame_id":""},"name":["elbow","wrist"],"position":[0.25,-0.5],"velocity":[],"effort":[]}"#
    );
}

#[test]
fn the_empty_message_has_one_placeholder_byte() {
    let codec = Codec::new("test_msgs/msg/Empty", ROS2MSG, b"", CDR).unwrap();
    assert_eq!(json(&codec, &[0, 1, 0, 0, 0]), "{}");
    let e = codec.check(&[0, 1, 0, 0]).unwrap_err();
    assert!(matches!(e, RosError::Truncated { offset: 4, .. }), "{e}");
}

#[test]
fn xcdr2_and_parameter_lists_are_refused_by_name() {
    let codec = Codec::new("p/msg/T", ROS2MSG, b"int32 x", CDR).unwrap();
    for (kind, name) in [
        (3u8, "PL_CDR_LE"),
        (7, "CDR2_LE"),
        (9, "D_CDR2_LE"),
        (10, "PL_CDR2_BE"),
        (40, "unknown"),
    ] {
        let e = codec.check(&[0, kind, 0, 0, 1, 0, 0, 0]).unwrap_err();
        assert!(e.to_string().contains(name), "{e}");
    }
    assert!(codec.check(&[1, 1, 0, 0, 1, 0, 0, 0]).is_err());
}

#[test]
fn hostile_payloads_are_errors_with_offsets() {
    let codec = Codec::new("p/msg/Mixed", ROS2MSG, MIXED.as_bytes(), CDR).unwrap();
    let good = mixed(&mut W::cdr(false));
    // Every truncation is an error, none panics.
    for len in 0..good.len() {
        let e = codec.check(&good[..len]).unwrap_err();
        let offset = match e {
            RosError::Truncated { offset, .. } | RosError::Length { offset, .. } => offset,
            other => panic!("{other}"),
        };
        assert!(offset <= len, "{offset} > {len}");
    }
    // A sequence length of 2^32 - 1, for primitives, strings and messages.
    for text in [
        "int32[] xs",
        "string[] xs",
        "p/Point[] xs\n===\nMSG: p/Point\nfloat64 x",
    ] {
        let c = Codec::new("p/msg/T", ROS2MSG, text.as_bytes(), CDR).unwrap();
        let e = c
            .check(&[0, 1, 0, 0, 255, 255, 255, 255, 0, 0, 0, 0])
            .unwrap_err();
        assert!(
            matches!(
                e,
                RosError::Length {
                    offset: 4,
                    len: 0xffff_ffff,
                    ..
                }
            ),
            "{text}: {e}"
        );
    }
    // A huge fixed array of messages that cost no bytes: bounded by the payload, not looped.
    let c = Codec::new(
        "p/msg/T",
        ROS2MSG,
        b"p/Z[4000000000] zs\n===\nMSG: p/Z\nint32[0] none\n",
        CDR,
    )
    .unwrap();
    assert!(matches!(
        c.check(&[0, 1, 0, 0]),
        Err(RosError::Length { .. })
    ));
    // A string that is not UTF-8.
    let c = Codec::new("p/msg/T", ROS2MSG, b"string s", CDR).unwrap();
    let e = c
        .check(&[0, 1, 0, 0, 3, 0, 0, 0, b'a', 0xff, 0])
        .unwrap_err();
    assert!(matches!(e, RosError::Utf8 { offset: 9 }), "{e}");
    // wstring: refused clearly.
    let c = Codec::new("p/msg/T", ROS2MSG, b"wstring w", CDR).unwrap();
    let e = c.check(&[0, 1, 0, 0, 0, 0, 0, 0]).unwrap_err();
    assert!(e.to_string().contains("wstring"), "{e}");
}

#[test]
fn service_events_have_info_then_request_and_response_sequences() {
    let codec = Codec::new(
        "example_interfaces/srv/AddTwoInts_Event",
        ROS2MSG,
        b"int64 a\nint64 b\n---\nint64 sum\n",
        CDR,
    )
    .unwrap();
    let mut w = W::cdr(false);
    w.u8(1).i32(5).u32(6);
    w.buf.extend_from_slice(&[9; 16]);
    w.put(7i64.to_le_bytes(), [0; 8]);
    w.u32(1)
        .put(2i64.to_le_bytes(), [0; 8])
        .put(3i64.to_le_bytes(), [0; 8]);
    w.u32(0);
    assert_eq!(
        json(&codec, &w.buf),
        r#"{"info":{"event_type":1,"stamp":{"sec":5,"nanosec":6},"client_gid":[9,9,9,9,9,9,9,9,9,9,9,9,9,9,9,9],"sequence_number":7},"request":[{"a":2,"b":3}],"response":[]}"#
    );
}

#[test]
fn ros1_has_no_alignment_no_nul_and_times_of_two_u32() {
    let text = "Header header\nuint8 a\nfloat64 b\nstring s\nduration d\nchar[] c\n";
    let codec = Codec::new("p/T", ROS1MSG, text.as_bytes(), ROS1).unwrap();
    let mut w = W::ros1();
    w.u32(9)
        .u32(10)
        .u32(11)
        .string("odom")
        .u8(1)
        .f64(2.5)
        .string("x")
        .i32(-1)
        .i32(5)
        .u32(2);
    w.buf.extend_from_slice(b"ok");
    assert_eq!(
        json(&codec, &w.buf),
        r#"{"header":{"seq":9,"stamp":{"sec":10,"nanosec":11},"frame_id":"odom"},"a":1,"b":2.5,"s":"x","d":{"sec":-1,"nanosec":5},"c":"b2s="}"#
    );
}

#[test]
fn encodings_must_match_the_schema() {
    let e = Codec::new("p/msg/T", ROS2MSG, b"int32 x", "wrong_format").unwrap_err();
    assert!(e.to_string().contains("wrong_format"), "{e}");
    assert!(Codec::new("p/T", ROS1MSG, b"int32 x", CDR).is_err());
    assert!(Codec::new("p/T", "jsonschema", b"{}", CDR).is_err());
}

#[test]
fn idl_schemas_decode_like_msg_schemas() {
    let idl = "module p { module msg { struct Point { double x; }; \
               struct Mixed { uint8 a; double b; string s; sequence<int32> xs; sequence<uint8> raw; \
               std_msgs::msg::Header header; float f; p::msg::Point points[2]; }; }; };\n\
               module std_msgs { module msg { struct Header { builtin_interfaces::msg::Time stamp; string frame_id; }; }; };\n\
               module builtin_interfaces { module msg { struct Time { int32 sec; uint32 nanosec; }; }; };";
    let codec = Codec::new("p/msg/Mixed", ROS2IDL, idl.as_bytes(), CDR).unwrap();
    assert_eq!(json(&codec, &mixed(&mut W::cdr(false))), MIXED_JSON);
}

#[test]
fn float_text_reads_back_exactly() {
    let codec = Codec::new("p/msg/T", ROS2MSG, b"float32 a\nfloat64 b\nfloat64 c", CDR).unwrap();
    let mut w = W::cdr(false);
    w.f32(1e-7).f64(1e300).f64(f64::NAN);
    let text = json(&codec, &w.buf);
    assert_eq!(text, r#"{"a":1.0000000116860974e-7,"b":1e+300,"c":"NaN"}"#);
}

proptest::proptest! {
    /// Arbitrary bytes through every schema shape the walker knows: an error or a value, never a panic, and
    /// JSON that parses whenever the walk succeeds.
    #[test]
    fn arbitrary_payloads_never_panic(data in proptest::collection::vec(proptest::num::u8::ANY, 0..256)) {
        for (text, encoding, message) in [
            (MIXED, ROS2MSG, CDR),
            ("string[] a\nuint8[<=3] b\nbool[2] c\nint64 d", ROS2MSG, CDR),
            ("Header h\ntime t\nint16[] xs\nstring s", ROS1MSG, ROS1),
        ] {
            let codec = Codec::new("p/msg/T", encoding, text.as_bytes(), message).unwrap();
            let mut out = Vec::new();
            if codec.write_json(&data, &mut out).is_ok() {
                serde_json::from_slice::<serde_json::Value>(&out).unwrap();
                proptest::prop_assert!(codec.decode(&data).is_ok());
            } else {
                proptest::prop_assert!(out.is_empty());
                proptest::prop_assert!(codec.decode(&data).is_err());
            }
        }
    }
}
