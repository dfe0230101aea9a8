//! The runtime that generated code calls: a bounds-checked big-endian [`Reader`], a [`Writer`],
//! and the [`Json`] conversion of field values.
//!
//! The reader is where hostile input is stopped: every read checks the remaining length first,
//! and [`Reader::check_count`] refuses an array whose elements could not possibly fit in the
//! remaining bytes *before* the generated code reserves memory for it, so an allocation never
//! exceeds what the input can justify.
//!
//! Elements that encode to no byte at all (the rows of `double x[n][m]` when `m` is 0, or a
//! struct without members) are valid, and no byte count can bound them. They draw instead on
//! an allowance of [`Reader::zero_size_allowance`] elements per message (its length in bytes
//! plus [`ZERO_SIZE_SLACK`]), summed over every array and nesting level: one such row per input
//! byte (a `Vec` row costs 24 bytes of memory), and a little more for short messages.
//!
//! ```
//! use lcmtypes::wire::{Reader, Writer};
//! let mut w = Writer::new();
//! w.i32(-5);
//! w.string("héllo").unwrap();
//! let bytes = w.into_bytes();
//! let mut r = Reader::new(&bytes);
//! assert_eq!(r.i32().unwrap(), -5);
//! assert_eq!(r.string().unwrap(), "héllo");
//! assert_eq!(r.remaining(), 0);
//! ```

pub use serde_json::{Map, Value};

use crate::error::{DecodeError, FieldProblem, MAX_MESSAGE_SIZE};

/// How many elements of zero encoded size a message may hold beyond one per byte of its length.
pub const ZERO_SIZE_SLACK: usize = 1024;

/// A cursor over a message's bytes.
#[derive(Debug)]
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Elements of zero encoded size still allowed in this message.
    zero_size_left: usize,
}

macro_rules! read_be {
    ($name:ident, $t:ty, $n:expr) => {
        #[doc = concat!("Reads a big-endian `", stringify!($t), "`.")]
        pub fn $name(&mut self) -> Result<$t, FieldProblem> {
            let b = self.take($n)?;
            let mut a = [0u8; $n];
            a.copy_from_slice(b);
            Ok(<$t>::from_be_bytes(a))
        }
    };
}

impl<'a> Reader<'a> {
    pub fn new(buf: &'a [u8]) -> Reader<'a> {
        Reader { buf, pos: 0, zero_size_left: Self::zero_size_allowance(buf.len()) }
    }

    /// How many elements that encode to no byte a message of `len` bytes may hold in total.
    pub fn zero_size_allowance(len: usize) -> usize {
        len.saturating_add(ZERO_SIZE_SLACK)
    }

    pub fn position(&self) -> usize {
        self.pos
    }

    pub fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], FieldProblem> {
        if n > self.remaining() {
            return Err(FieldProblem::Truncated { offset: self.pos, needed: n, remaining: self.remaining() });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    read_be!(i8, i8, 1);
    read_be!(i16, i16, 2);
    read_be!(i32, i32, 4);
    read_be!(i64, i64, 8);
    read_be!(u8, u8, 1);
    read_be!(u64, u64, 8);
    read_be!(f32, f32, 4);
    read_be!(f64, f64, 8);

    /// A boolean is one byte; like LCM's own decoders, any non-zero byte is `true`.
    pub fn boolean(&mut self) -> Result<bool, FieldProblem> {
        Ok(self.u8()? != 0)
    }

    /// An LCM string: int32 length counting the NUL, the UTF-8 bytes, the NUL.
    pub fn string(&mut self) -> Result<String, FieldProblem> {
        let len = self.i32()?;
        if len < 1 {
            return Err(FieldProblem::BadStringLength(len as i64));
        }
        let bytes = self.take(len as usize)?;
        let (body, last) = bytes.split_at(bytes.len() - 1);
        if last != [0] {
            return Err(FieldProblem::MissingNul { len: len as usize });
        }
        if let Some(at) = body.iter().position(|b| *b == 0) {
            return Err(FieldProblem::InteriorNul { at });
        }
        match std::str::from_utf8(body) {
            Ok(s) => Ok(s.to_string()),
            Err(e) => Err(FieldProblem::BadUtf8 { valid_up_to: e.valid_up_to() }),
        }
    }

    /// `n` raw bytes (a `byte` array).
    pub fn bytes(&mut self, n: usize) -> Result<Vec<u8>, FieldProblem> {
        Ok(self.take(n)?.to_vec())
    }

    /// Refuses an array of `count` elements of at least `elem_min` bytes each that cannot fit in
    /// the remaining input: call before reserving memory for it. Elements of `elem_min` 0 are
    /// taken from the message's allowance of such elements instead (see the module docs).
    pub fn check_count(&mut self, count: usize, elem_min: usize) -> Result<(), FieldProblem> {
        if elem_min == 0 {
            if count > self.zero_size_left {
                return Err(FieldProblem::TooManyEmptyElements {
                    count,
                    left: self.zero_size_left,
                    allowance: Self::zero_size_allowance(self.buf.len()),
                });
            }
            self.zero_size_left -= count;
            return Ok(());
        }
        let needed = count as u128 * elem_min as u128;
        if needed > self.remaining() as u128 {
            return Err(FieldProblem::LengthExceedsInput { count, needed, remaining: self.remaining() });
        }
        Ok(())
    }
}

/// The element count a length member gives; negative lengths are refused.
pub fn length(v: i64) -> Result<usize, FieldProblem> {
    if v < 0 {
        return Err(FieldProblem::NegativeLength(v));
    }
    usize::try_from(v).map_err(|_| FieldProblem::NegativeLength(v))
}

/// The smallest encoded size of one element whose inner dimensions are `inner_dims` and whose
/// scalar takes at least `base` bytes (saturating; a negative dimension counts as 0, it is
/// refused when that dimension is read).
pub fn elem_min(inner_dims: &[i64], base: usize) -> usize {
    inner_dims.iter().fold(base, |acc, d| acc.saturating_mul((*d).max(0).try_into().unwrap_or(usize::MAX)))
}

/// Converts the elements read for a fixed dimension into an array.
pub fn into_array<T, const N: usize>(v: Vec<T>) -> Result<[T; N], FieldProblem> {
    v.try_into().map_err(|_| FieldProblem::ArraySize)
}

/// The fingerprint of a message, after the size checks every decoder makes.
pub fn peek_fingerprint(bytes: &[u8]) -> Result<u64, DecodeError> {
    if bytes.len() > MAX_MESSAGE_SIZE {
        return Err(DecodeError::TooLarge { len: bytes.len() });
    }
    if bytes.len() < 8 {
        return Err(DecodeError::TooShort { len: bytes.len() });
    }
    let mut a = [0u8; 8];
    a.copy_from_slice(&bytes[..8]);
    Ok(u64::from_be_bytes(a))
}

/// A growing big-endian buffer.
#[derive(Debug, Default)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    pub fn new() -> Writer {
        Writer { buf: Vec::new() }
    }
    pub fn len(&self) -> usize {
        self.buf.len()
    }
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }
    pub fn i8(&mut self, v: i8) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub fn i16(&mut self, v: i16) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub fn i32(&mut self, v: i32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub fn i64(&mut self, v: i64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_be_bytes());
    }
    pub fn boolean(&mut self, v: bool) {
        self.buf.push(v as u8);
    }
    pub fn bytes(&mut self, v: &[u8]) {
        self.buf.extend_from_slice(v);
    }
    /// Writes an LCM string; `Err(at)` if it holds a NUL byte at `at` (LCM strings cannot).
    /// A string too long for the int32 length is caught by the 2^28 message limit.
    pub fn string(&mut self, s: &str) -> Result<(), usize> {
        if let Some(at) = s.bytes().position(|b| b == 0) {
            return Err(at);
        }
        let len = i32::try_from(s.len() + 1).unwrap_or(i32::MAX);
        self.i32(len);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        Ok(())
    }
}

/// Where a JSON value did not fit the message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JsonProblem {
    /// `.field[2].inner`
    pub path: String,
    pub problem: String,
}

impl JsonProblem {
    fn new(problem: impl Into<String>) -> JsonProblem {
        JsonProblem { path: String::new(), problem: problem.into() }
    }
    fn prefixed(mut self, prefix: &str) -> JsonProblem {
        self.path = format!("{prefix}{}", self.path);
        self
    }
}

/// JSON conversion of field values: keys are LCM field names, nested types objects, arrays
/// lists, byte arrays lists of integers, booleans booleans. Non-finite floats become `null`
/// (JSON has no NaN or infinity), and `null` reads back as NaN.
pub trait Json: Sized {
    fn to_json_value(&self) -> Value;
    fn from_json_value(v: &Value) -> Result<Self, JsonProblem>;
}

macro_rules! json_int {
    ($t:ty) => {
        impl Json for $t {
            fn to_json_value(&self) -> Value {
                Value::from(*self)
            }
            fn from_json_value(v: &Value) -> Result<Self, JsonProblem> {
                let i =
                    v.as_i64().ok_or_else(|| JsonProblem::new(format!("expected an integer, found {v}")))?;
                <$t>::try_from(i)
                    .map_err(|_| JsonProblem::new(format!("{i} is out of range for {}", stringify!($t))))
            }
        }
    };
}
json_int!(i8);
json_int!(i16);
json_int!(i32);
json_int!(i64);
json_int!(u8);

impl Json for f64 {
    fn to_json_value(&self) -> Value {
        serde_json::Number::from_f64(*self).map(Value::Number).unwrap_or(Value::Null)
    }
    fn from_json_value(v: &Value) -> Result<Self, JsonProblem> {
        match v {
            Value::Null => Ok(f64::NAN),
            _ => v.as_f64().ok_or_else(|| JsonProblem::new(format!("expected a number, found {v}"))),
        }
    }
}

impl Json for f32 {
    fn to_json_value(&self) -> Value {
        (*self as f64).to_json_value()
    }
    fn from_json_value(v: &Value) -> Result<Self, JsonProblem> {
        f64::from_json_value(v).map(|x| x as f32)
    }
}

impl Json for bool {
    fn to_json_value(&self) -> Value {
        Value::Bool(*self)
    }
    fn from_json_value(v: &Value) -> Result<Self, JsonProblem> {
        v.as_bool().ok_or_else(|| JsonProblem::new(format!("expected true or false, found {v}")))
    }
}

impl Json for String {
    fn to_json_value(&self) -> Value {
        Value::String(self.clone())
    }
    fn from_json_value(v: &Value) -> Result<Self, JsonProblem> {
        v.as_str()
            .map(str::to_string)
            .ok_or_else(|| JsonProblem::new(format!("expected a string, found {v}")))
    }
}

fn json_list<T: Json>(v: &Value) -> Result<Vec<T>, JsonProblem> {
    let a = v.as_array().ok_or_else(|| JsonProblem::new(format!("expected a list, found {v}")))?;
    a.iter()
        .enumerate()
        .map(|(i, e)| T::from_json_value(e).map_err(|p| p.prefixed(&format!("[{i}]"))))
        .collect()
}

impl<T: Json> Json for Vec<T> {
    fn to_json_value(&self) -> Value {
        Value::Array(self.iter().map(Json::to_json_value).collect())
    }
    fn from_json_value(v: &Value) -> Result<Self, JsonProblem> {
        json_list(v)
    }
}

impl<T: Json, const N: usize> Json for [T; N] {
    fn to_json_value(&self) -> Value {
        Value::Array(self.iter().map(Json::to_json_value).collect())
    }
    fn from_json_value(v: &Value) -> Result<Self, JsonProblem> {
        let list: Vec<T> = json_list(v)?;
        let n = list.len();
        list.try_into()
            .map_err(|_| JsonProblem::new(format!("expected a list of exactly {N} elements, found {n}")))
    }
}

/// The object of a struct's JSON, refusing keys that are not fields (a typo would otherwise be
/// silently ignored).
pub fn json_object<'v>(v: &'v Value, fields: &[&str]) -> Result<&'v Map<String, Value>, JsonProblem> {
    let o = v.as_object().ok_or_else(|| JsonProblem::new(format!("expected an object, found {v}")))?;
    if let Some(k) = o.keys().find(|k| !fields.contains(&k.as_str())) {
        return Err(JsonProblem::new(format!("unknown field `{k}` (the fields are: {})", fields.join(", "))));
    }
    Ok(o)
}

/// One field of a struct's JSON.
pub fn json_field<T: Json>(o: &Map<String, Value>, name: &str) -> Result<T, JsonProblem> {
    let v = o
        .get(name)
        .ok_or_else(|| JsonProblem::new(format!("missing field `{name}`")).prefixed(&format!(".{name}")))?;
    T::from_json_value(v).map_err(|p| p.prefixed(&format!(".{name}")))
}
