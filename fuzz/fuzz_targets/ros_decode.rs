//! Fuzz target: arbitrary bytes → ROS schema parsing and message decoding (`snakefarm::ros`). The first byte
//! picks a fixed schema (high bit clear) or says the schema text is fuzzed too (high bit set: the text runs to
//! the first 0 byte, the message follows it). Nothing may panic; a message that decodes to JSON text decodes
//! to a value too and its JSON parses, one that does not leaves the output untouched.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use snakefarm::ros::{CDR, Codec, ROS1, ROS1MSG, ROS2IDL, ROS2MSG};

/// (schema name, schema encoding, schema text, message encoding).
const SCHEMAS: [(&str, &str, &str, &str); 6] = [
    (
        "p/msg/Mixed",
        ROS2MSG,
        "uint8 a\nfloat64 b\nstring s\nint32[] xs\nuint8[] raw\nHeader header\nfloat32 f\nPoint[2] points\n\
         char[3] c\nbool[<=2] flags\nstring<=4[] names\n===\nMSG: p/Point\nfloat64 x\n",
        CDR,
    ),
    ("test_msgs/msg/Empty", ROS2MSG, "", CDR),
    (
        "example_interfaces/srv/AddTwoInts_Event",
        ROS2MSG,
        "int64 a\nint64 b\n---\nint64 sum\n",
        CDR,
    ),
    (
        "p/msg/Nested",
        ROS2MSG,
        "A[] a\n===\nMSG: p/A\nB[] b\nstring s\n===\nMSG: p/B\nfloat64[] v\nuint16 w\n",
        CDR,
    ),
    (
        "p/msg/T",
        ROS2IDL,
        "module p { module msg { struct T { sequence<double, 3> v; string<5> s; int16 g[2]; octet o; }; }; };",
        CDR,
    ),
    (
        "p/T",
        ROS1MSG,
        "Header h\ntime t\nduration d\nint16[] xs\nstring s\nchar[] c\n",
        ROS1,
    ),
];

fn codecs() -> &'static [Codec] {
    static CODECS: OnceLock<Vec<Codec>> = OnceLock::new();
    CODECS.get_or_init(|| {
        SCHEMAS
            .iter()
            .map(|(name, encoding, text, message)| {
                Codec::new(name, encoding, text.as_bytes(), message).expect("the fixed schemas parse")
            })
            .collect()
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, rest)) = data.split_first() else {
        return;
    };
    let owned;
    let (codec, payload) = if pick & 0x80 == 0 {
        let codecs = codecs();
        (&codecs[usize::from(pick) % codecs.len()], rest)
    } else {
        let split = rest.iter().position(|&b| b == 0).unwrap_or(rest.len());
        let (text, payload) = (&rest[..split], rest.get(split + 1..).unwrap_or_default());
        let (encoding, message) = [(ROS2MSG, CDR), (ROS2IDL, CDR), (ROS1MSG, ROS1)][usize::from(pick) % 3];
        owned = match Codec::new("p/msg/T", encoding, text, message) {
            Ok(c) => c,
            Err(_) => return,
        };
        (&owned, payload)
    };
    let mut out = Vec::new();
    match codec.write_json(payload, &mut out) {
        Ok(()) => {
            serde_json::from_slice::<serde_json::Value>(&out).expect("the JSON text parses");
            assert!(codec.decode(payload).is_ok(), "JSON decodes but the value does not");
        }
        Err(_) => {
            assert!(out.is_empty(), "a failed decode left output");
            assert!(codec.decode(payload).is_err(), "the value decodes but the JSON does not");
        }
    }
});
