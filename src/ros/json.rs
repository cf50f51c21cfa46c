//! ROS decoding, JSON: a [`super::walk::Sink`] that writes the message as JSON text straight into a buffer:
//! field names as in the definition, byte arrays as base64, 64-bit integers as numbers, non-finite floats as
//! the strings `"NaN"`, `"Infinity"`, `"-Infinity"` (as protobuf's JSON mapping does), floats in their
//! shortest round-trip form (`float32` as the f64 it widens to, which is what the Python decoders give).

use super::schema::{Field, Message};
use super::walk::Sink;

pub(crate) struct JsonSink<'o> {
    pub(crate) out: &'o mut Vec<u8>,
}

fn non_finite(out: &mut Vec<u8>, nan: bool, positive: bool) {
    out.extend_from_slice(match (nan, positive) {
        (true, _) => b"\"NaN\"",
        (false, true) => b"\"Infinity\"",
        (false, false) => b"\"-Infinity\"",
    });
}

impl Sink for JsonSink<'_> {
    fn begin_message(&mut self, _message: &Message) {
        self.out.push(b'{');
    }

    fn field(&mut self, index: usize, field: &Field) {
        if index > 0 {
            self.out.push(b',');
        }
        self.out.extend_from_slice(&field.key);
    }

    fn end_message(&mut self) {
        self.out.push(b'}');
    }

    fn begin_array(&mut self, len: usize) {
        self.out.reserve(len * 2 + 2);
        self.out.push(b'[');
    }

    fn element(&mut self, index: usize) {
        if index > 0 {
            self.out.push(b',');
        }
    }

    fn end_array(&mut self) {
        self.out.push(b']');
    }

    fn bool(&mut self, v: bool) {
        self.out
            .extend_from_slice(if v { b"true" } else { b"false" });
    }

    fn int(&mut self, v: i64) {
        self.out
            .extend_from_slice(itoa::Buffer::new().format(v).as_bytes());
    }

    fn uint(&mut self, v: u64) {
        self.out
            .extend_from_slice(itoa::Buffer::new().format(v).as_bytes());
    }

    /// As the f64 it widens to: the value the Python decoders give, exactly.
    fn float32(&mut self, v: f32) {
        self.float64(f64::from(v));
    }

    fn float64(&mut self, v: f64) {
        if v.is_finite() {
            // The shortest text that reads back as this f64, always with `.` or an exponent (what
            // serde_json writes, through the same crate; core's `Debug` took 8 % of `cat`'s CPU samples on
            // the image bag's joint states and transforms, this takes 3 %).
            self.out
                .extend_from_slice(zmij::Buffer::new().format_finite(v).as_bytes());
        } else {
            non_finite(self.out, v.is_nan(), v > 0.0);
        }
    }

    fn string(&mut self, v: &str) {
        serde_json::to_writer(&mut *self.out, v).expect("invariant: a str serializes");
    }

    fn bytes(&mut self, v: &[u8]) {
        self.out.reserve(v.len().div_ceil(3) * 4 + 2);
        self.out.push(b'"');
        base64_simd::STANDARD.encode_append(v, self.out);
        self.out.push(b'"');
    }
}
