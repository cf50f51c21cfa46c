//! ROS decoding, the walk: message bytes + a [`Schema`] → calls on a [`Sink`] (JSON text, a [`super::Value`]),
//! in field order. One walker for both wires: CDR (XCDR1, little- or big-endian, alignment counted from the end
//! of the 4-byte encapsulation header) and ROS 1 (little-endian, no alignment, strings without NUL).
//!
//! Hostile bytes cannot make it allocate or loop more than the payload pays for: a length is checked against
//! the bytes left before anything is read, and nested messages draw on a budget proportional to the payload.

use super::RosError;
use super::schema::{Array, Dialect, Field, Message, Prim, Schema, Type};

/// What a walk writes into.
pub(crate) trait Sink {
    fn begin_message(&mut self, message: &Message);
    /// Before the value of field `index`.
    fn field(&mut self, index: usize, field: &Field);
    fn end_message(&mut self);
    fn begin_array(&mut self, len: usize);
    /// Before element `index` of an array (not for byte arrays, which come whole through [`Sink::bytes`]).
    fn element(&mut self, index: usize);
    fn end_array(&mut self);
    fn bool(&mut self, v: bool);
    fn int(&mut self, v: i64);
    fn uint(&mut self, v: u64);
    fn float32(&mut self, v: f32);
    fn float64(&mut self, v: f64);
    fn string(&mut self, v: &str);
    fn bytes(&mut self, v: &[u8]);
}

/// The encapsulation kinds of the 4-byte CDR header (DDS-XTypes 1.3, 7.6.3.1.2), by the second byte.
const KINDS: [&str; 12] = [
    "CDR_BE",
    "CDR_LE",
    "PL_CDR_BE",
    "PL_CDR_LE",
    "",
    "",
    "CDR2_BE",
    "CDR2_LE",
    "D_CDR2_BE",
    "D_CDR2_LE",
    "PL_CDR2_BE",
    "PL_CDR2_LE",
];

/// Nested messages a payload of `len` bytes may hold (an Empty message costs one byte, any other at least
/// one field; only types made of zero-length arrays cost nothing).
fn budget(len: usize) -> usize {
    len.saturating_mul(4).saturating_add(64)
}

/// Walks one message of `schema` in `data` into `sink`.
pub(crate) fn walk(schema: &Schema, data: &[u8], sink: &mut impl Sink) -> Result<(), RosError> {
    let mut r = match schema.dialect {
        Dialect::Ros1 => Reader {
            data,
            pos: 0,
            origin: 0,
            big_endian: false,
            max_align: 1,
            ros1: true,
            budget: budget(data.len()),
        },
        Dialect::Ros2 => {
            let Some(header) = data.get(..4) else {
                return Err(RosError::Truncated {
                    offset: 0,
                    needed: 4,
                    left: data.len(),
                });
            };
            let kind = header[1];
            if header[0] != 0 || kind > 1 {
                let name = KINDS.get(usize::from(kind)).copied().unwrap_or_default();
                return Err(RosError::Encapsulation {
                    kind: u16::from_be_bytes([header[0], header[1]]),
                    name: if header[0] == 0 && !name.is_empty() {
                        name
                    } else {
                        "unknown"
                    },
                });
            }
            Reader {
                data,
                pos: 4,
                origin: 4,
                big_endian: kind == 0,
                max_align: 8,
                ros1: false,
                budget: budget(data.len()),
            }
        }
    };
    r.message(schema, schema.root, sink)
}

struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
    /// Where alignment is counted from.
    origin: usize,
    big_endian: bool,
    /// 8 in CDR, 1 (none) in ROS 1.
    max_align: usize,
    ros1: bool,
    /// Nested messages still allowed.
    budget: usize,
}

macro_rules! read_prim {
    ($self:ident, $t:ty, $bytes:expr) => {{
        let b: [u8; size_of::<$t>()] = $bytes.try_into().expect("invariant: sized slice");
        if $self.big_endian {
            <$t>::from_be_bytes(b)
        } else {
            <$t>::from_le_bytes(b)
        }
    }};
}

impl<'a> Reader<'a> {
    fn left(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    fn align(&mut self, size: usize) {
        let a = size.min(self.max_align);
        if a > 1 {
            let rel = self.pos - self.origin;
            self.pos += (a - rel % a) % a;
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], RosError> {
        if n > self.left() {
            return Err(RosError::Truncated {
                offset: self.pos.min(self.data.len()),
                needed: n,
                left: self.left(),
            });
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u32(&mut self) -> Result<u32, RosError> {
        self.align(4);
        let b = self.take(4)?;
        Ok(read_prim!(self, u32, b))
    }

    /// A sequence or array length, checked against what is left: each element takes at least `min_size`
    /// bytes.
    fn check_len(&self, len: usize, min_size: usize, at: usize) -> Result<(), RosError> {
        if len.saturating_mul(min_size) > self.left() {
            return Err(RosError::Length {
                offset: at,
                len,
                left: self.left(),
            });
        }
        Ok(())
    }

    fn message(
        &mut self,
        schema: &Schema,
        index: usize,
        sink: &mut impl Sink,
    ) -> Result<(), RosError> {
        if self.budget == 0 {
            return Err(RosError::TooManyMessages { offset: self.pos });
        }
        self.budget -= 1;
        let m = &schema.messages[index];
        sink.begin_message(m);
        if m.fields.is_empty() && !self.ros1 {
            // rosidl gives an empty message one `uint8 structure_needs_at_least_one_member`.
            self.take(1)?;
        }
        for (i, f) in m.fields.iter().enumerate() {
            sink.field(i, f);
            match f.array {
                Array::Single => self.single(schema, f, sink)?,
                Array::Fixed(n) => self.array(schema, f, n as usize, self.pos, sink)?,
                Array::Bounded(_) | Array::Unbounded => {
                    let at = self.pos;
                    let n = self.u32()? as usize;
                    self.array(schema, f, n, at, sink)?;
                }
            }
        }
        sink.end_message();
        Ok(())
    }

    fn single(&mut self, schema: &Schema, f: &Field, sink: &mut impl Sink) -> Result<(), RosError> {
        match f.ty {
            Type::Prim(p) => {
                self.align(p.size());
                let b = self.take(p.size())?;
                self.prim(p, b, sink);
            }
            Type::String => self.string(sink)?,
            Type::WString => return Err(self.wstring(f)),
            Type::Message(m) => self.message(schema, m, sink)?,
        }
        Ok(())
    }

    fn wstring(&self, f: &Field) -> RosError {
        RosError::WString {
            field: f.name.clone(),
            offset: self.pos,
        }
    }

    fn array(
        &mut self,
        schema: &Schema,
        f: &Field,
        n: usize,
        at: usize,
        sink: &mut impl Sink,
    ) -> Result<(), RosError> {
        match f.ty {
            Type::Prim(p) if p.is_byte() => {
                self.check_len(n, 1, at)?;
                let b = self.take(n)?;
                sink.bytes(b);
            }
            Type::Prim(p) => {
                let size = p.size();
                if n > 0 {
                    self.align(size);
                }
                self.check_len(n, size, at)?;
                let b = self.take(n * size)?;
                sink.begin_array(n);
                for (i, e) in b.chunks_exact(size).enumerate() {
                    sink.element(i);
                    self.prim(p, e, sink);
                }
                sink.end_array();
            }
            Type::String => {
                self.check_len(n, 4, at)?;
                sink.begin_array(n);
                for i in 0..n {
                    sink.element(i);
                    self.string(sink)?;
                }
                sink.end_array();
            }
            Type::WString => return Err(self.wstring(f)),
            Type::Message(m) => {
                if n > self.budget {
                    return Err(RosError::Length {
                        offset: at,
                        len: n,
                        left: self.left(),
                    });
                }
                sink.begin_array(n);
                for i in 0..n {
                    sink.element(i);
                    self.message(schema, m, sink)?;
                }
                sink.end_array();
            }
        }
        Ok(())
    }

    fn string(&mut self, sink: &mut impl Sink) -> Result<(), RosError> {
        let at = self.pos;
        let len = self.u32()? as usize;
        self.check_len(len, 1, at)?;
        let b = self.take(len)?;
        // CDR counts the terminating NUL (writers differ on whether an empty string is 0 or 1 byte); ROS 1
        // has none.
        let text = if self.ros1 {
            b
        } else {
            &b[..len.saturating_sub(1)]
        };
        let s = std::str::from_utf8(text).map_err(|e| RosError::Utf8 {
            offset: at + 4 + e.valid_up_to(),
        })?;
        sink.string(s);
        Ok(())
    }

    fn prim(&self, p: Prim, b: &[u8], sink: &mut impl Sink) {
        match p {
            Prim::Bool => sink.bool(b[0] != 0),
            Prim::I8 => sink.int(i64::from(b[0] as i8)),
            Prim::U8 | Prim::Octet | Prim::Char => sink.uint(u64::from(b[0])),
            Prim::I16 => sink.int(i64::from(read_prim!(self, i16, b))),
            Prim::U16 => sink.uint(u64::from(read_prim!(self, u16, b))),
            Prim::I32 => sink.int(i64::from(read_prim!(self, i32, b))),
            Prim::U32 => sink.uint(u64::from(read_prim!(self, u32, b))),
            Prim::I64 => sink.int(read_prim!(self, i64, b)),
            Prim::U64 => sink.uint(read_prim!(self, u64, b)),
            Prim::F32 => sink.float32(read_prim!(self, f32, b)),
            Prim::F64 => sink.float64(read_prim!(self, f64, b)),
        }
    }
}

/// A sink that keeps nothing: a walk only to check that a message decodes.
pub(crate) struct NullSink;

impl Sink for NullSink {
    fn begin_message(&mut self, _message: &Message) {}
    fn field(&mut self, _index: usize, _field: &Field) {}
    fn end_message(&mut self) {}
    fn begin_array(&mut self, _len: usize) {}
    fn element(&mut self, _index: usize) {}
    fn end_array(&mut self) {}
    fn bool(&mut self, _v: bool) {}
    fn int(&mut self, _v: i64) {}
    fn uint(&mut self, _v: u64) {}
    fn float32(&mut self, _v: f32) {}
    fn float64(&mut self, _v: f64) {}
    fn string(&mut self, _v: &str) {}
    fn bytes(&mut self, _v: &[u8]) {}
}
