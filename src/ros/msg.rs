//! ROS schemas, text: `ros2msg` / `ros1msg` schema data (a `.msg` or `.srv` text, then each dependency after a
//! line of `=` and `MSG: pkg/Type`) → raw definitions whose type names are not resolved yet ([`super::schema`]
//! resolves them).

use super::RosError;
use super::schema::{Array, Constant, Dialect, Prim, RawBase, RawField, RawMessage, normalize};

/// One section of the schema text: the type it defines and its lines.
struct Section<'a> {
    name: String,
    text: Vec<&'a str>,
}

/// Splits schema text at lines of three or more `=`; a section's `MSG: pkg/Type` line names it (the first
/// section is `root`).
fn sections<'a>(root: &str, text: &'a str) -> Vec<Section<'a>> {
    let mut out = vec![Section {
        name: root.to_owned(),
        text: Vec::new(),
    }];
    for line in text.lines() {
        let trimmed = line.trim();
        if trimmed.len() >= 3 && trimmed.bytes().all(|b| b == b'=') {
            out.push(Section {
                name: String::new(),
                text: Vec::new(),
            });
            continue;
        }
        let last = out
            .last_mut()
            .expect("invariant: there is always a section");
        if let Some(name) = trimmed.strip_prefix("MSG:")
            && last.name.is_empty()
        {
            name.trim().clone_into(&mut last.name);
            continue;
        }
        last.text.push(line);
    }
    out
}

/// Parses `ros2msg` / `ros1msg` schema text of the type `root` (a `pkg/Type` or `pkg/msg/Type` name) into
/// its definition and its dependencies'. For a service (`root` is `pkg/srv/X_Event` or its text has a line
/// `---`), the first section gives `X_Request` and `X_Response`.
pub(crate) fn parse(
    root: &str,
    text: &str,
    dialect: Dialect,
) -> Result<(Vec<RawMessage>, Option<Service>), RosError> {
    let mut out = Vec::new();
    let mut service = None;
    for (index, section) in sections(root, text).into_iter().enumerate() {
        if section.name.is_empty() {
            if section.text.iter().all(|l| is_blank(l)) {
                continue;
            }
            return Err(RosError::Schema {
                what: "a dependency section has no `MSG: pkg/Type` line".into(),
                line: section
                    .text
                    .first()
                    .map(|l| (*l).to_owned())
                    .unwrap_or_default(),
            });
        }
        let (package, _) = split_name(&section.name)?;
        let parts: Vec<&[&str]> = section.text.split(|l| l.trim() == "---").collect();
        if index == 0 && parts.len() > 1 {
            if parts.len() != 2 {
                return Err(RosError::Schema {
                    what: format!(
                        "{root}: a service has one `---` line, this has {}",
                        parts.len() - 1
                    ),
                    line: "---".into(),
                });
            }
            let base = service_base(&section.name);
            let request = format!("{base}_Request");
            let response = format!("{base}_Response");
            out.push(parse_one(&request, package, parts[0], dialect)?);
            out.push(parse_one(&response, package, parts[1], dialect)?);
            service = Some(Service { request, response });
        } else {
            out.push(parse_one(&section.name, package, &section.text, dialect)?);
        }
    }
    Ok((out, service))
}

/// The request and response types of a service schema.
#[derive(Debug)]
pub(crate) struct Service {
    pub(crate) request: String,
    pub(crate) response: String,
}

/// `pkg/srv/X_Event` → `pkg/X` (normalized), `pkg/X` → `pkg/X`.
fn service_base(name: &str) -> String {
    let n = normalize(name);
    match n.strip_suffix("_Event") {
        Some(base) => base.to_owned(),
        None => n,
    }
}

/// Package and type of a `pkg/Type` or `pkg/msg/Type` name.
pub(crate) fn split_name(name: &str) -> Result<(&str, &str), RosError> {
    let mut parts = name.split('/');
    match (parts.next(), parts.clone().next_back(), parts.count()) {
        (Some(p), Some(t), 1 | 2) if !p.is_empty() && !t.is_empty() => Ok((p, t)),
        _ => Err(RosError::Schema {
            what: "a type name is not `pkg/Type` or `pkg/msg/Type`".into(),
            line: name.to_owned(),
        }),
    }
}

fn is_blank(line: &str) -> bool {
    let t = line.trim();
    t.is_empty() || t.starts_with('#')
}

/// Drops a `#` comment that is not inside a quoted string.
fn strip_comment(s: &str) -> &str {
    let mut quote = None;
    let mut escaped = false;
    for (i, c) in s.char_indices() {
        match (quote, c) {
            (Some(_), '\\') if !escaped => {
                escaped = true;
                continue;
            }
            (Some(q), c) if c == q && !escaped => quote = None,
            (None, '"' | '\'') => quote = Some(c),
            (None, '#') => return s[..i].trim_end(),
            _ => {}
        }
        escaped = false;
    }
    s.trim_end()
}

fn parse_one(
    name: &str,
    package: &str,
    lines: &[&str],
    dialect: Dialect,
) -> Result<RawMessage, RosError> {
    let mut message = RawMessage {
        name: normalize(name),
        package: package.to_owned(),
        fields: Vec::new(),
        constants: Vec::new(),
    };
    for line in lines {
        if is_blank(line) {
            continue;
        }
        let bad = |what: &str| RosError::Schema {
            what: format!("{name}: {what}"),
            line: (*line).to_owned(),
        };
        let line = line.trim();
        let (type_token, rest) = line
            .split_once(char::is_whitespace)
            .ok_or_else(|| bad("a field needs a type and a name"))?;
        let rest = rest.trim_start();
        let (base, array) = parse_type(type_token, dialect).map_err(|what| bad(&what))?;
        let name_end = rest
            .find(|c: char| c.is_whitespace() || c == '=' || c == '#')
            .unwrap_or(rest.len());
        let field_name = &rest[..name_end];
        if field_name.is_empty()
            || !field_name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_')
        {
            return Err(bad("a field name is letters, digits and `_`"));
        }
        let after = rest[name_end..].trim_start();
        if let Some(value) = after.strip_prefix('=') {
            // String constants keep everything after `=` (a `#` included) in ROS 1; ROS 2 strips comments.
            let value = if matches!(base, RawBase::String { .. }) && dialect == Dialect::Ros1 {
                value.trim()
            } else {
                strip_comment(value).trim()
            };
            message.constants.push(Constant {
                name: field_name.to_owned(),
                type_name: type_token.to_owned(),
                value: value.to_owned(),
            });
        } else {
            let default = strip_comment(after).trim();
            message.fields.push(RawField {
                name: field_name.to_owned(),
                base,
                array,
                default: (!default.is_empty()).then(|| default.to_owned()),
            });
        }
    }
    Ok(message)
}

/// A type token: `base`, `base[]`, `base[N]`, `base[<=N]`, with `string<=N` bounds.
fn parse_type(token: &str, dialect: Dialect) -> Result<(RawBase, Array), String> {
    let (base, array) = match token.find('[') {
        None => (token, Array::Single),
        Some(i) => {
            let inner = token[i + 1..]
                .strip_suffix(']')
                .ok_or_else(|| format!("`{token}`: an array type ends with `]`"))?;
            let array = if inner.is_empty() {
                Array::Unbounded
            } else if let Some(n) = inner.strip_prefix("<=") {
                Array::Bounded(parse_bound(n, token)?)
            } else {
                Array::Fixed(parse_bound(inner, token)?)
            };
            (&token[..i], array)
        }
    };
    let (base, bound) = match base.split_once("<=") {
        Some((b, n)) => (b, Some(parse_bound(n, token)?)),
        None => (base, None),
    };
    let raw = match (base, dialect) {
        ("string", _) => RawBase::String { bound },
        ("wstring", Dialect::Ros2) => RawBase::WString,
        _ if bound.is_some() => return Err(format!("`{token}`: only strings have a `<=` bound")),
        _ => match prim(base, dialect) {
            Some(p) => RawBase::Prim(p),
            None => RawBase::Named(base.to_owned()),
        },
    };
    Ok((raw, array))
}

fn parse_bound(n: &str, token: &str) -> Result<u32, String> {
    n.parse()
        .map_err(|_| format!("`{token}`: `{n}` is not a size"))
}

/// A primitive type name of `dialect`.
pub(crate) fn prim(name: &str, dialect: Dialect) -> Option<Prim> {
    Some(match name {
        "bool" => Prim::Bool,
        "int16" => Prim::I16,
        "uint16" => Prim::U16,
        "int32" => Prim::I32,
        "uint32" => Prim::U32,
        "int64" => Prim::I64,
        "uint64" => Prim::U64,
        "float32" => Prim::F32,
        "float64" => Prim::F64,
        // ROS 2: `byte` is an octet (its arrays are bytes), `char` an unsigned 8-bit character.
        "byte" if dialect == Dialect::Ros2 => Prim::Octet,
        "char" if dialect == Dialect::Ros2 => Prim::Char,
        // ROS 1: `byte` is a deprecated alias of int8, `char` of uint8.
        "int8" | "byte" => Prim::I8,
        "uint8" | "char" => Prim::U8,
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_constants_defaults_and_bounds() {
        let text = "# comment\nuint8 DEBUG=10\nstring S=\"a # b\" # c\nstring<=22 s 'Hello\\'w#x' # d\n\
                    int32[3] a [0, 1, -1]\nfloat64[<=4] b\nbyte[] c\nHeader h\n\
                    ===\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n";
        let (m, service) = parse("p/msg/T", text, Dialect::Ros2).unwrap();
        assert!(service.is_none());
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].name, "p/T");
        assert_eq!(m[0].constants.len(), 2);
        assert_eq!(m[0].constants[1].value, "\"a # b\"");
        let f = &m[0].fields;
        assert_eq!(f.len(), 5);
        assert!(matches!(f[0].base, RawBase::String { bound: Some(22) }));
        assert_eq!(f[0].default.as_deref(), Some("'Hello\\'w#x'"));
        assert_eq!(f[1].array, Array::Fixed(3));
        assert_eq!(f[1].default.as_deref(), Some("[0, 1, -1]"));
        assert_eq!(f[2].array, Array::Bounded(4));
        assert!(matches!(f[3].base, RawBase::Prim(Prim::Octet)));
        assert!(matches!(&f[4].base, RawBase::Named(n) if n == "Header"));
        assert_eq!(m[1].name, "std_msgs/Header");
        assert_eq!(m[1].package, "std_msgs");
    }

    #[test]
    fn a_service_splits_into_request_and_response() {
        let (m, service) = parse(
            "example_interfaces/srv/AddTwoInts_Event",
            "int64 a\nint64 b\n---\nint64 sum\n",
            Dialect::Ros2,
        )
        .unwrap();
        let service = service.unwrap();
        assert_eq!(service.request, "example_interfaces/AddTwoInts_Request");
        assert_eq!(m[0].fields.len(), 2);
        assert_eq!(m[1].name, "example_interfaces/AddTwoInts_Response");
        assert_eq!(m[1].fields[0].name, "sum");
    }

    #[test]
    fn bad_lines_are_errors_naming_the_line() {
        for text in [
            "int32",
            "int32[x] a",
            "int32<=3 a",
            "int32 a-b",
            "int32[3 a",
        ] {
            let e = parse("p/T", text, Dialect::Ros2).unwrap_err();
            assert!(e.to_string().contains(text), "{e}");
        }
        let e = parse("p/T", "int32 a\n===\nint32 b\n", Dialect::Ros2).unwrap_err();
        assert!(e.to_string().contains("MSG:"), "{e}");
    }
}
