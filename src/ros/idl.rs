//! ROS schemas, IDL: `ros2idl` schema data (each type's `.idl` after a line of `=` and `IDL: pkg/msg/Type`) →
//! raw definitions. The subset rosbag2 writes (what `rosidl_adapter` generates): nested `module`s, `struct`s,
//! `const`s (in `X_Constants` modules), `typedef`s of arrays, `sequence<T>` / `sequence<T, N>`, `string<N>`,
//! `T name[N]`, annotations (`@verbatim (…)`, `@default (…)`: skipped), `#include` and other `#` lines,
//! `//` and `/* */` comments. Anything else is an error with its byte offset in the schema text.

use std::collections::HashMap;

use super::RosError;
use super::schema::{Array, Constant, Prim, RawBase, RawField, RawMessage, normalize};

#[derive(Debug, Clone, PartialEq)]
enum Tok<'a> {
    Ident(&'a str),
    Number(&'a str),
    Str,
    Punct(u8),
}

/// Splits `text` into tokens with their byte offsets; `::`-scoped names are one identifier.
fn tokens(text: &str) -> Result<Vec<(usize, Tok<'_>)>, RosError> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    let mut line_start = true;
    while i < b.len() {
        let c = b[i];
        if c == b'\n' {
            line_start = true;
            i += 1;
            continue;
        }
        if c.is_ascii_whitespace() {
            i += 1;
            continue;
        }
        let at_line_start = line_start;
        line_start = false;
        let rest = &text[i..];
        if (at_line_start && (c == b'#' || rest.starts_with("IDL:") || rest.starts_with("===")))
            || rest.starts_with("//")
        {
            i += rest.find('\n').unwrap_or(rest.len());
        } else if rest.starts_with("/*") {
            let end = rest.find("*/").ok_or_else(|| RosError::Idl {
                what: "a comment is not closed".into(),
                offset: i,
            })?;
            i += end + 2;
        } else if c == b'"' {
            let mut j = i + 1;
            while j < b.len() && b[j] != b'"' {
                j += if b[j] == b'\\' { 2 } else { 1 };
            }
            if j >= b.len() {
                return Err(RosError::Idl {
                    what: "a string is not closed".into(),
                    offset: i,
                });
            }
            out.push((i, Tok::Str));
            i = j + 1;
        } else if c.is_ascii_alphabetic() || c == b'_' {
            let mut j = i;
            while j < b.len()
                && (b[j].is_ascii_alphanumeric()
                    || b[j] == b'_'
                    || (b[j] == b':' && b.get(j + 1) == Some(&b':')))
            {
                j += if b[j] == b':' { 2 } else { 1 };
            }
            out.push((i, Tok::Ident(&text[i..j])));
            i = j;
        } else if c.is_ascii_digit() || c == b'-' || c == b'.' {
            let mut j = i + 1;
            while j < b.len() && (b[j].is_ascii_alphanumeric() || b[j] == b'.' || b[j] == b'-') {
                j += 1;
            }
            out.push((i, Tok::Number(&text[i..j])));
            i = j;
        } else if b"{};<>,[]()=@".contains(&c) {
            out.push((i, Tok::Punct(c)));
            i += 1;
        } else {
            return Err(RosError::Idl {
                what: format!(
                    "unexpected character `{}`",
                    rest.chars().next().unwrap_or(' ')
                ),
                offset: i,
            });
        }
    }
    Ok(out)
}

/// A field type: its base and, for sequences, their array kind.
type IdlType = (RawBase, Array);

struct Parser<'a> {
    text: &'a str,
    toks: Vec<(usize, Tok<'a>)>,
    pos: usize,
    end: usize,
    modules: Vec<&'a str>,
    typedefs: HashMap<String, IdlType>,
    messages: Vec<RawMessage>,
    constants: HashMap<String, Vec<Constant>>,
}

impl<'a> Parser<'a> {
    fn offset(&self) -> usize {
        self.toks.get(self.pos).map_or(self.end, |t| t.0)
    }

    fn err(&self, what: impl Into<String>) -> RosError {
        RosError::Idl {
            what: what.into(),
            offset: self.offset(),
        }
    }

    fn peek(&self) -> Option<&Tok<'a>> {
        self.toks.get(self.pos).map(|t| &t.1)
    }

    fn next(&mut self) -> Result<Tok<'a>, RosError> {
        let t = self
            .toks
            .get(self.pos)
            .map(|t| t.1.clone())
            .ok_or_else(|| self.err("the schema ends early"))?;
        self.pos += 1;
        Ok(t)
    }

    fn punct(&mut self, c: u8) -> Result<(), RosError> {
        match self.next()? {
            Tok::Punct(p) if p == c => Ok(()),
            _ => {
                self.pos -= 1;
                Err(self.err(format!("expected `{}`", c as char)))
            }
        }
    }

    fn ident(&mut self) -> Result<&'a str, RosError> {
        if let Tok::Ident(s) = self.next()? {
            return Ok(s);
        }
        self.pos -= 1;
        Err(self.err("expected a name"))
    }

    fn number(&mut self) -> Result<u32, RosError> {
        if let Tok::Number(n) = self.next()? {
            return n.parse().map_err(|_| {
                self.pos -= 1;
                self.err(format!("`{n}` is not a size"))
            });
        }
        self.pos -= 1;
        Err(self.err("expected a size"))
    }

    /// Skips `@name` or `@name (…)`.
    fn annotations(&mut self) -> Result<(), RosError> {
        while self.peek() == Some(&Tok::Punct(b'@')) {
            self.pos += 1;
            self.ident()?;
            if self.peek() == Some(&Tok::Punct(b'(')) {
                let mut depth = 0usize;
                loop {
                    match self.next()? {
                        Tok::Punct(b'(') => depth += 1,
                        Tok::Punct(b')') => {
                            depth -= 1;
                            if depth == 0 {
                                break;
                            }
                        }
                        _ => {}
                    }
                }
            }
        }
        Ok(())
    }

    fn definitions(&mut self, nested: bool) -> Result<(), RosError> {
        loop {
            self.annotations()?;
            match self.peek() {
                None if !nested => return Ok(()),
                Some(Tok::Punct(b'}')) if nested => return Ok(()),
                _ => {}
            }
            match self.ident()? {
                "module" => {
                    let name = self.ident()?;
                    self.punct(b'{')?;
                    self.modules.push(name);
                    self.definitions(true)?;
                    self.modules.pop();
                    self.punct(b'}')?;
                    self.punct(b';')?;
                }
                "struct" => self.structure()?,
                "const" => {
                    let type_start = self.offset();
                    self.type_spec()?;
                    let type_end = self.offset();
                    let name = self.ident()?;
                    self.punct(b'=')?;
                    let start = self.offset();
                    while self.peek().is_some_and(|t| *t != Tok::Punct(b';')) {
                        self.pos += 1;
                    }
                    let value_end = self.offset();
                    self.punct(b';')?;
                    let module = self.modules.join("/");
                    self.constants.entry(module).or_default().push(Constant {
                        name: name.to_owned(),
                        type_name: self.text[type_start..type_end].trim().to_owned(),
                        value: self.text[start..value_end].trim().to_owned(),
                    });
                }
                "typedef" => {
                    let (base, array) = self.type_spec()?;
                    let name = self.ident()?;
                    let array = self.declarator_array(array)?;
                    self.punct(b';')?;
                    self.typedefs.insert(name.to_owned(), (base, array));
                }
                other => {
                    return Err(
                        self.err(format!("`{other}` is not part of the IDL rosbag2 writes"))
                    );
                }
            }
        }
    }

    /// `[N]` after a declarator.
    fn declarator_array(&mut self, array: Array) -> Result<Array, RosError> {
        if self.peek() != Some(&Tok::Punct(b'[')) {
            return Ok(array);
        }
        if array != Array::Single {
            return Err(self.err("arrays of sequences or of arrays are not ROS types"));
        }
        self.pos += 1;
        let n = self.number()?;
        self.punct(b']')?;
        if self.peek() == Some(&Tok::Punct(b'[')) {
            return Err(self.err("multi-dimensional arrays are not ROS types"));
        }
        Ok(Array::Fixed(n))
    }

    fn structure(&mut self) -> Result<(), RosError> {
        let name = self.ident()?;
        self.punct(b'{')?;
        let package = self.modules.first().copied().unwrap_or_default().to_owned();
        let mut message = RawMessage {
            name: normalize(&format!("{}/{name}", self.modules.join("/"))),
            package,
            fields: Vec::new(),
            constants: Vec::new(),
        };
        loop {
            self.annotations()?;
            if self.peek() == Some(&Tok::Punct(b'}')) {
                break;
            }
            let (base, array) = self.type_spec()?;
            loop {
                let field = self.ident()?;
                let array = self.declarator_array(array)?;
                message.fields.push(RawField {
                    name: field.to_owned(),
                    base: base.clone(),
                    array,
                    default: None,
                });
                if self.peek() == Some(&Tok::Punct(b',')) {
                    self.pos += 1;
                } else {
                    break;
                }
            }
            self.punct(b';')?;
        }
        self.punct(b'}')?;
        self.punct(b';')?;
        // rosidl gives an empty message one placeholder member; the walker reads that byte for any empty
        // message, so it is not a field here either.
        if message.fields.len() == 1
            && message.fields[0].name == "structure_needs_at_least_one_member"
        {
            message.fields.clear();
        }
        self.messages.push(message);
        Ok(())
    }

    fn type_spec(&mut self) -> Result<IdlType, RosError> {
        let at = self.offset();
        let word = self.ident()?;
        let prim = |p| Ok((RawBase::Prim(p), Array::Single));
        match word {
            "sequence" => {
                self.punct(b'<')?;
                let (base, inner) = self.type_spec()?;
                if inner != Array::Single {
                    return Err(self.err("sequences of sequences are not ROS types"));
                }
                let array = if self.peek() == Some(&Tok::Punct(b',')) {
                    self.pos += 1;
                    Array::Bounded(self.number()?)
                } else {
                    Array::Unbounded
                };
                self.punct(b'>')?;
                Ok((base, array))
            }
            "string" => {
                let bound = if self.peek() == Some(&Tok::Punct(b'<')) {
                    self.pos += 1;
                    let n = self.number()?;
                    self.punct(b'>')?;
                    Some(n)
                } else {
                    None
                };
                Ok((RawBase::String { bound }, Array::Single))
            }
            "wstring" => {
                if self.peek() == Some(&Tok::Punct(b'<')) {
                    self.pos += 1;
                    self.number()?;
                    self.punct(b'>')?;
                }
                Ok((RawBase::WString, Array::Single))
            }
            "boolean" => prim(Prim::Bool),
            "octet" => prim(Prim::Octet),
            "char" => prim(Prim::Char),
            "int8" => prim(Prim::I8),
            "uint8" => prim(Prim::U8),
            "int16" | "short" => prim(Prim::I16),
            "uint16" => prim(Prim::U16),
            "int32" => prim(Prim::I32),
            "uint32" => prim(Prim::U32),
            "int64" => prim(Prim::I64),
            "uint64" => prim(Prim::U64),
            "float" => prim(Prim::F32),
            "double" => prim(Prim::F64),
            "long" => match self.peek() {
                Some(Tok::Ident("long")) => {
                    self.pos += 1;
                    prim(Prim::I64)
                }
                Some(Tok::Ident("double")) => Err(self.err("`long double` is not decoded")),
                _ => prim(Prim::I32),
            },
            "unsigned" => match self.ident()? {
                "short" => prim(Prim::U16),
                "long" if self.peek() == Some(&Tok::Ident("long")) => {
                    self.pos += 1;
                    prim(Prim::U64)
                }
                "long" => prim(Prim::U32),
                other => Err(self.err(format!("`unsigned {other}` is not an IDL type"))),
            },
            "wchar" => Err(RosError::Idl {
                what: "`wchar` is not decoded".into(),
                offset: at,
            }),
            name => {
                let last = name.rsplit("::").next().unwrap_or(name);
                if let Some(t) = self.typedefs.get(last) {
                    return Ok(t.clone());
                }
                Ok((RawBase::Named(name.to_owned()), Array::Single))
            }
        }
    }
}

/// Parses `ros2idl` schema text whose root type is `root`.
pub(crate) fn parse(root: &str, text: &str) -> Result<Vec<RawMessage>, RosError> {
    let toks = tokens(text)?;
    let mut p = Parser {
        text,
        toks,
        pos: 0,
        end: text.len(),
        modules: Vec::new(),
        typedefs: HashMap::new(),
        messages: Vec::new(),
        constants: HashMap::new(),
    };
    p.definitions(false)?;
    let mut messages = p.messages;
    for m in &mut messages {
        if let Some(c) = p
            .constants
            .remove(&format!("{}_Constants", m.name.replace('/', "/msg/")))
        {
            m.constants = c;
        }
    }
    let root = normalize(root);
    let at = messages
        .iter()
        .position(|m| m.name == root)
        .ok_or_else(|| RosError::Idl {
            what: format!("the schema defines no struct {root}"),
            offset: text.len(),
        })?;
    let r = messages.remove(at);
    messages.insert(0, r);
    Ok(messages)
}

#[cfg(test)]
mod tests {
    use super::*;

    const POINT: &str = r#"================================================================================
IDL: geometry_msgs/msg/Polygon
// generated from rosidl_adapter/resource/msg.idl.em
#include "geometry_msgs/msg/Point32.idl"

module geometry_msgs {
  module msg {
    module Polygon_Constants {
      const uint8 KIND = 3;
      const string NAME = "a;b";
    };
    typedef double double__9[9];
    @verbatim (language="comment", text=
      "A specification of a polygon" "\n"
      "(closed)")
    struct Polygon {
      sequence<geometry_msgs::msg::Point32> points;
      double__9 covariance;
      string<10> label, other;
      sequence<uint8, 4> raw;
      @default (value=1)
      unsigned long long big;
      int32 grid[3];
    };
  };
};

================================================================================
IDL: geometry_msgs/msg/Point32
module geometry_msgs {
  module msg {
    /* a point */
    struct Point32 {
      float x;
      float y;
      float z;
    };
  };
};
"#;

    #[test]
    fn the_rosbag2_subset_parses() {
        let m = parse("geometry_msgs/msg/Polygon", POINT).unwrap();
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].name, "geometry_msgs/Polygon");
        assert_eq!(m[0].constants.len(), 2);
        assert_eq!(m[0].constants[1].value, "\"a;b\"");
        assert_eq!(m[0].constants[0].type_name, "uint8");
        let f = &m[0].fields;
        let names: Vec<&str> = f.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "points",
                "covariance",
                "label",
                "other",
                "raw",
                "big",
                "grid"
            ]
        );
        assert_eq!(f[0].array, Array::Unbounded);
        assert!(matches!(&f[0].base, RawBase::Named(n) if n == "geometry_msgs::msg::Point32"));
        assert_eq!(
            (f[1].base.clone(), f[1].array),
            (RawBase::Prim(Prim::F64), Array::Fixed(9))
        );
        assert_eq!(f[3].base, RawBase::String { bound: Some(10) });
        assert_eq!(f[4].array, Array::Bounded(4));
        assert_eq!(f[5].base, RawBase::Prim(Prim::U64));
        assert_eq!(f[6].array, Array::Fixed(3));
        assert_eq!(m[1].fields.len(), 3);
    }

    #[test]
    fn errors_carry_the_offset() {
        let text = "module a { module msg { struct B { int32 x } }; };";
        let RosError::Idl { offset, .. } = parse("a/msg/B", text).unwrap_err() else {
            panic!("an IDL error");
        };
        assert_eq!(&text[offset..=offset], "}");
        for bad in [
            "module a { union U {}; };",
            "module a { struct S { wchar c; }; };",
            "/* open",
        ] {
            assert!(
                matches!(parse("a/S", bad), Err(RosError::Idl { .. })),
                "{bad}"
            );
        }
        assert!(
            parse(
                "a/msg/Missing",
                "module a { module msg { struct B { int32 x; }; }; };"
            )
            .is_err()
        );
    }
}
