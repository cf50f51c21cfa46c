//! ROS schemas, resolved: raw definitions from [`super::msg`] or [`super::idl`] → one [`Schema`] whose field
//! types point at message indices, with builtin types added, recursion refused and nesting bounded, ready for
//! the walker.

use std::collections::HashMap;

use super::RosError;

/// Deepest nesting of message types a schema may have.
pub(crate) const MAX_DEPTH: usize = 64;

/// Which wire format and type names a schema is written for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dialect {
    /// ROS 2 (`ros2msg`, `ros2idl`; CDR on the wire).
    Ros2,
    /// ROS 1 (`ros1msg`; ROS 1 serialization).
    Ros1,
}

/// A primitive type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prim {
    Bool,
    I8,
    U8,
    /// ROS 2 `byte` (IDL `octet`): an unsigned byte whose arrays are bytes.
    Octet,
    /// ROS 2 `char`: an unsigned 8-bit character, printed as its number.
    Char,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Prim {
    /// Size on the wire, which is also its CDR alignment.
    pub(crate) fn size(self) -> usize {
        match self {
            Prim::Bool | Prim::I8 | Prim::U8 | Prim::Octet | Prim::Char => 1,
            Prim::I16 | Prim::U16 => 2,
            Prim::I32 | Prim::U32 | Prim::F32 => 4,
            Prim::I64 | Prim::U64 | Prim::F64 => 8,
        }
    }

    /// Whether arrays of it are printed as bytes (base64).
    pub(crate) fn is_byte(self) -> bool {
        matches!(self, Prim::U8 | Prim::Octet)
    }
}

/// How many values a field holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Array {
    Single,
    /// `T[N]`: exactly N, no length on the wire.
    Fixed(u32),
    /// `T[<=N]`: a length, then at most N (a longer sequence is decoded as it is, like the Python decoders).
    Bounded(u32),
    /// `T[]`: a length, then the values.
    Unbounded,
}

/// A field type as written, not resolved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum RawBase {
    Prim(Prim),
    String { bound: Option<u32> },
    WString,
    Named(String),
}

#[derive(Debug, Clone)]
pub(crate) struct RawField {
    pub(crate) name: String,
    pub(crate) base: RawBase,
    pub(crate) array: Array,
    pub(crate) default: Option<String>,
}

/// A constant: part of the definition, not of the wire.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Constant {
    pub name: String,
    pub type_name: String,
    pub value: String,
}

#[derive(Debug, Clone)]
pub(crate) struct RawMessage {
    /// `pkg/Type`.
    pub(crate) name: String,
    /// The package unqualified field types are looked up in.
    pub(crate) package: String,
    pub(crate) fields: Vec<RawField>,
    pub(crate) constants: Vec<Constant>,
}

/// A resolved field type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Type {
    Prim(Prim),
    String,
    /// Not decoded: the Python decoders do not either, and its CDR form differs between middlewares.
    WString,
    /// Index into [`Schema::messages`].
    Message(usize),
}

#[derive(Debug, Clone)]
pub struct Field {
    pub name: String,
    /// `"name":`, JSON-escaped.
    pub(crate) key: Box<[u8]>,
    pub ty: Type,
    pub array: Array,
    /// The default value as written in the definition (not on the wire).
    pub default: Option<String>,
    /// The bound of a `string<=N`.
    pub string_bound: Option<u32>,
}

#[derive(Debug, Clone)]
pub struct Message {
    /// `pkg/Type`.
    pub name: String,
    pub fields: Vec<Field>,
    pub constants: Vec<Constant>,
}

/// A message type and everything it depends on.
#[derive(Debug, Clone)]
pub struct Schema {
    pub(crate) dialect: Dialect,
    pub(crate) messages: Vec<Message>,
    pub(crate) root: usize,
}

impl Schema {
    #[must_use]
    pub fn root(&self) -> &Message {
        &self.messages[self.root]
    }

    #[must_use]
    pub fn message(&self, index: usize) -> &Message {
        &self.messages[index]
    }

    /// Resolves `raw` (the root first) into a schema, adding the builtin types it uses and does not define.
    pub(crate) fn resolve(dialect: Dialect, mut raw: Vec<RawMessage>) -> Result<Schema, RosError> {
        let root_name = raw
            .first()
            .map(|m| m.name.clone())
            .ok_or_else(|| RosError::Schema {
                what: "the schema defines no type".into(),
                line: String::new(),
            })?;
        let mut index: HashMap<String, usize> = HashMap::new();
        for (i, m) in raw.iter().enumerate() {
            index.entry(m.name.clone()).or_insert(i);
        }
        // Builtins on demand: looked up when a name does not resolve otherwise.
        let mut messages: Vec<Option<Message>> = vec![None; raw.len()];
        let mut i = 0;
        while i < raw.len() {
            let m = raw[i].clone();
            let mut fields = Vec::with_capacity(m.fields.len());
            for f in &m.fields {
                let (ty, string_bound) = match &f.base {
                    RawBase::Prim(p) => (Type::Prim(*p), None),
                    RawBase::String { bound } => (Type::String, *bound),
                    RawBase::WString => (Type::WString, None),
                    RawBase::Named(n) => {
                        let target = lookup(dialect, n, &m.package, &index).or_else(|| {
                            let (name, def) = builtin(dialect, n, &m.package)?;
                            if let Some(&at) = index.get(&name) {
                                return Some(at);
                            }
                            let at = raw.len();
                            raw.push(def);
                            index.insert(name, at);
                            messages.push(None);
                            Some(at)
                        });
                        let Some(target) = target else {
                            return Err(RosError::UnknownType {
                                message: m.name.clone(),
                                field: f.name.clone(),
                                type_name: n.clone(),
                            });
                        };
                        (Type::Message(target), None)
                    }
                };
                let mut key = Vec::with_capacity(f.name.len() + 3);
                serde_json::to_writer(&mut key, f.name.as_str())
                    .expect("invariant: a str serializes");
                key.push(b':');
                fields.push(Field {
                    name: f.name.clone(),
                    key: key.into(),
                    ty,
                    array: f.array,
                    default: f.default.clone(),
                    string_bound,
                });
            }
            messages[i] = Some(Message {
                name: m.name,
                fields,
                constants: m.constants,
            });
            i += 1;
        }
        let messages: Vec<Message> = messages
            .into_iter()
            .map(|m| m.expect("invariant: every raw message was resolved"))
            .collect();
        let schema = Schema {
            dialect,
            messages,
            root: index[&root_name],
        };
        schema.check_depth(schema.root, &mut Vec::new())?;
        Ok(schema)
    }

    /// Refuses recursive types and nesting deeper than [`MAX_DEPTH`].
    fn check_depth(&self, at: usize, path: &mut Vec<usize>) -> Result<(), RosError> {
        if path.contains(&at) {
            return Err(RosError::Recursive {
                type_name: self.messages[at].name.clone(),
            });
        }
        if path.len() >= MAX_DEPTH {
            return Err(RosError::TooDeep {
                type_name: self.messages[at].name.clone(),
                max: MAX_DEPTH,
            });
        }
        path.push(at);
        for f in &self.messages[at].fields {
            if let Type::Message(m) = f.ty {
                self.check_depth(m, path)?;
            }
        }
        path.pop();
        Ok(())
    }
}

/// `pkg/msg/Type` or `pkg::msg::Type` → `pkg/Type`.
pub(crate) fn normalize(name: &str) -> String {
    let parts: Vec<&str> = name.split(['/', ':']).filter(|p| !p.is_empty()).collect();
    match parts.as_slice() {
        [p, _, t] => format!("{p}/{t}"),
        _ => parts.join("/"),
    }
}

fn lookup(
    dialect: Dialect,
    name: &str,
    package: &str,
    index: &HashMap<String, usize>,
) -> Option<usize> {
    let full = if name.contains('/') || name.contains("::") {
        normalize(name)
    } else if name == "Header" {
        "std_msgs/Header".to_owned()
    } else if dialect == Dialect::Ros2 && (name == "time" || name == "duration") {
        return None;
    } else {
        format!("{package}/{name}")
    };
    index.get(&full).copied()
}

/// A builtin type the schema uses without defining it: `Header`, `time` and `duration` (ROS 1 primitives,
/// `builtin_interfaces` in ROS 2), `builtin_interfaces/{Time,Duration}`, `service_msgs/ServiceEventInfo`.
fn builtin(dialect: Dialect, name: &str, package: &str) -> Option<(String, RawMessage)> {
    let field = |name: &str, base: RawBase, array: Array| RawField {
        name: name.to_owned(),
        base,
        array,
        default: None,
    };
    let prim = RawBase::Prim;
    let named = |n: &str| RawBase::Named(n.to_owned());
    let full = if name.contains('/') || name.contains("::") {
        normalize(name)
    } else if name == "Header" {
        "std_msgs/Header".to_owned()
    } else {
        match (dialect, name) {
            (Dialect::Ros1, "time" | "duration") => format!("builtin/{name}"),
            (Dialect::Ros2, "time") => "builtin_interfaces/Time".to_owned(),
            (Dialect::Ros2, "duration") => "builtin_interfaces/Duration".to_owned(),
            _ => format!("{package}/{name}"),
        }
    };
    let fields = match (dialect, full.as_str()) {
        (Dialect::Ros1, "builtin/time") => vec![
            field("sec", prim(Prim::U32), Array::Single),
            field("nanosec", prim(Prim::U32), Array::Single),
        ],
        (Dialect::Ros1, "builtin/duration") => vec![
            field("sec", prim(Prim::I32), Array::Single),
            field("nanosec", prim(Prim::I32), Array::Single),
        ],
        (Dialect::Ros1, "std_msgs/Header") => vec![
            field("seq", prim(Prim::U32), Array::Single),
            field("stamp", named("time"), Array::Single),
            field("frame_id", RawBase::String { bound: None }, Array::Single),
        ],
        (Dialect::Ros2, "builtin_interfaces/Time" | "builtin_interfaces/Duration") => vec![
            field("sec", prim(Prim::I32), Array::Single),
            field("nanosec", prim(Prim::U32), Array::Single),
        ],
        (Dialect::Ros2, "std_msgs/Header") => vec![
            field("stamp", named("builtin_interfaces/Time"), Array::Single),
            field("frame_id", RawBase::String { bound: None }, Array::Single),
        ],
        (Dialect::Ros2, "service_msgs/ServiceEventInfo") => vec![
            field("event_type", prim(Prim::U8), Array::Single),
            field("stamp", named("builtin_interfaces/Time"), Array::Single),
            field("client_gid", prim(Prim::Char), Array::Fixed(16)),
            field("sequence_number", prim(Prim::I64), Array::Single),
        ],
        _ => return None,
    };
    let package = full.split('/').next().unwrap_or_default().to_owned();
    Some((
        full.clone(),
        RawMessage {
            name: full,
            package,
            fields,
            constants: Vec::new(),
        },
    ))
}

/// The wire layout rosbag2 gives a service event `X_Event`: `service_msgs/ServiceEventInfo info`, then
/// `X_Request[<=1] request` and `X_Response[<=1] response`.
pub(crate) fn service_event(name: &str, request: &str, response: &str) -> RawMessage {
    let field = |n: &str, t: &str, array| RawField {
        name: n.to_owned(),
        base: RawBase::Named(t.to_owned()),
        array,
        default: None,
    };
    let name = normalize(name);
    RawMessage {
        package: name.split('/').next().unwrap_or_default().to_owned(),
        name,
        fields: vec![
            field("info", "service_msgs/ServiceEventInfo", Array::Single),
            field("request", request, Array::Bounded(1)),
            field("response", response, Array::Bounded(1)),
        ],
        constants: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msg::parse;

    fn schema(root: &str, text: &str, dialect: Dialect) -> Result<Schema, RosError> {
        Schema::resolve(dialect, parse(root, text, dialect)?.0)
    }

    #[test]
    fn unqualified_types_resolve_in_the_containing_package_and_builtins_are_added() {
        let s = schema(
            "p/msg/A",
            "B b\nHeader h\nbuiltin_interfaces/Time t\n===\nMSG: p/B\nint8 x\n",
            Dialect::Ros2,
        )
        .unwrap();
        let names: Vec<&str> = s.messages.iter().map(|m| m.name.as_str()).collect();
        assert_eq!(
            names,
            ["p/A", "p/B", "std_msgs/Header", "builtin_interfaces/Time"]
        );
        assert_eq!(s.root().fields[0].ty, Type::Message(1));
        let ros1 = schema("p/A", "Header h\ntime t\nduration d\n", Dialect::Ros1).unwrap();
        assert_eq!(ros1.messages.len(), 4);
        assert_eq!(ros1.messages[2].name, "builtin/time");
    }

    #[test]
    fn recursion_unknown_types_and_deep_nesting_are_refused() {
        let e = schema("p/A", "B b\n===\nMSG: p/B\nA[] a\n", Dialect::Ros2).unwrap_err();
        assert!(matches!(e, RosError::Recursive { .. }), "{e}");
        let e = schema("p/A", "q/Nope n\n", Dialect::Ros2).unwrap_err();
        assert!(e.to_string().contains("q/Nope"), "{e}");
        let mut text = String::from("T0 x\n");
        for i in 0..70 {
            text += &[
                "===\nMSG: p/T",
                &i.to_string(),
                "\nT",
                &(i + 1).to_string(),
                " x\n",
            ]
            .concat();
        }
        text.push_str("===\nMSG: p/T70\nint8 x\n");
        let e = schema("p/A", &text, Dialect::Ros2).unwrap_err();
        assert!(matches!(e, RosError::TooDeep { .. }), "{e}");
    }

    #[test]
    fn names_normalize() {
        assert_eq!(normalize("a/msg/B"), "a/B");
        assert_eq!(normalize("a::msg::B"), "a/B");
        assert_eq!(normalize("a/B"), "a/B");
    }
}
