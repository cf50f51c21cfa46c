//! ROS decoding, values: a [`super::walk::Sink`] that builds a typed dynamic [`Value`], and [`FieldPath`]s
//! (`pose.pose.position.x`, `transforms.0.transform`) resolved once against a schema and then looked up in
//! each decoded value, for readers that take a few fields of each message (`convert`).

use super::RosError;
use super::schema::{Array, Field, Message, Schema, Type};
use super::walk::Sink;

/// A decoded message or field. Messages hold their fields in definition order (names are in the schema).
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Int(i64),
    Uint(u64),
    Float32(f32),
    Float64(f64),
    String(String),
    /// `uint8` and `byte` arrays.
    Bytes(Vec<u8>),
    Array(Vec<Value>),
    Message(Vec<Value>),
}

impl Value {
    /// The number this value holds, as f64 (integers above 2^53 round).
    #[must_use]
    pub fn as_f64(&self) -> Option<f64> {
        Some(match *self {
            Value::Bool(b) => f64::from(u8::from(b)),
            Value::Int(v) => v as f64,
            Value::Uint(v) => v as f64,
            Value::Float32(v) => f64::from(v),
            Value::Float64(v) => v,
            _ => return None,
        })
    }

    #[must_use]
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::String(s) => Some(s),
            _ => None,
        }
    }

    /// The value at `path` inside this one (`None` where an array is shorter than an index asks).
    #[must_use]
    pub fn at(&self, path: &FieldPath) -> Option<&Value> {
        let mut v = self;
        for step in &path.steps {
            v = match (v, *step) {
                (Value::Message(fields), Step::Field(i)) => fields.get(i)?,
                (Value::Array(items), Step::Index(i)) => items.get(i)?,
                _ => return None,
            };
        }
        Some(v)
    }

    /// The element of the array at `values` whose name in the string array at `names` is `name`, as f64:
    /// a `sensor_msgs/JointState`'s `position` of joint `name` is `joint(&names, &position, name)`.
    #[must_use]
    pub fn joint(&self, names: &FieldPath, values: &FieldPath, name: &str) -> Option<f64> {
        let Value::Array(names) = self.at(names)? else {
            return None;
        };
        let i = names.iter().position(|n| n.as_str() == Some(name))?;
        match self.at(values)? {
            Value::Array(items) => items.get(i)?.as_f64(),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Step {
    Field(usize),
    Index(usize),
}

/// A dotted path of field names and array indices, resolved against one schema.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldPath {
    steps: Vec<Step>,
    /// The type at the end of the path, and whether it is an array.
    pub ty: Type,
    pub is_array: bool,
}

impl FieldPath {
    /// Resolves `path` (`a.b.0.c`) against `schema`'s root type.
    pub fn resolve(schema: &Schema, path: &str) -> Result<FieldPath, RosError> {
        let mut steps = Vec::new();
        let mut at = Type::Message(schema.root);
        let mut is_array = false;
        let unknown = |what: &str| RosError::Path {
            path: path.to_owned(),
            what: what.to_owned(),
            type_name: schema.root().name.clone(),
        };
        for part in path.split('.') {
            if is_array {
                let i: usize = part
                    .parse()
                    .map_err(|_| unknown(&format!("`{part}` is not an array index")))?;
                steps.push(Step::Index(i));
                is_array = false;
                continue;
            }
            let Type::Message(m) = at else {
                return Err(unknown(&format!(
                    "`{part}` is below a field that is not a message"
                )));
            };
            let message = schema.message(m);
            let (i, f) = message
                .fields
                .iter()
                .enumerate()
                .find(|(_, f)| f.name == part)
                .ok_or_else(|| unknown(&format!("{} has no field `{part}`", message.name)))?;
            steps.push(Step::Field(i));
            at = f.ty;
            is_array = f.array != Array::Single && !matches!(f.ty, Type::Prim(p) if p.is_byte());
        }
        Ok(FieldPath {
            steps,
            ty: at,
            is_array,
        })
    }
}

/// Builds a [`Value`].
#[derive(Default)]
pub(crate) struct ValueSink {
    stack: Vec<Vec<Value>>,
    pub(crate) done: Option<Value>,
}

/// Elements reserved up front at most (the walker has checked lengths against the payload).
const RESERVE_MAX: usize = 4096;

impl ValueSink {
    fn push(&mut self, v: Value) {
        match self.stack.last_mut() {
            Some(top) => top.push(v),
            None => self.done = Some(v),
        }
    }
}

impl Sink for ValueSink {
    fn begin_message(&mut self, message: &Message) {
        self.stack.push(Vec::with_capacity(message.fields.len()));
    }

    fn field(&mut self, _index: usize, _field: &Field) {}

    fn end_message(&mut self) {
        let fields = self.stack.pop().expect("invariant: begin before end");
        self.push(Value::Message(fields));
    }

    fn begin_array(&mut self, len: usize) {
        self.stack.push(Vec::with_capacity(len.min(RESERVE_MAX)));
    }

    fn element(&mut self, _index: usize) {}

    fn end_array(&mut self) {
        let items = self.stack.pop().expect("invariant: begin before end");
        self.push(Value::Array(items));
    }

    fn bool(&mut self, v: bool) {
        self.push(Value::Bool(v));
    }

    fn int(&mut self, v: i64) {
        self.push(Value::Int(v));
    }

    fn uint(&mut self, v: u64) {
        self.push(Value::Uint(v));
    }

    fn float32(&mut self, v: f32) {
        self.push(Value::Float32(v));
    }

    fn float64(&mut self, v: f64) {
        self.push(Value::Float64(v));
    }

    fn string(&mut self, v: &str) {
        self.push(Value::String(v.to_owned()));
    }

    fn bytes(&mut self, v: &[u8]) {
        self.push(Value::Bytes(v.to_vec()));
    }
}
