//! The decodable form of a checked [`lcmgen::TypeSet`] and the dynamic decoder over it.
//!
//! [`Table::new`] resolves every member once (nested types to indices, variable dimensions to
//! the index of their length member, the smallest encoded size of each element type), so
//! decoding walks plain vectors. The decoder reads with `lcmtypes`' bounds-checked
//! [`Reader`] and makes the same checks, in the same order, as the generated code: the same
//! bytes give the same JSON, or the same error (type, field path and problem).
//!
//! ```
//! # use lcm_typedb::TypeDb;
//! let mut db = TypeDb::empty();
//! db.add_sources(&[("p.lcm", "package p; struct v_t { int32_t n; double x[n][2]; }")]).unwrap();
//! let bytes = [&db.fingerprint_of("p.v_t").unwrap().to_be_bytes()[..], &1i32.to_be_bytes(),
//!              &1.5f64.to_be_bytes(), &(-2.0f64).to_be_bytes()].concat();
//! assert_eq!(db.decode(&bytes).unwrap().value, serde_json::json!({"n": 1, "x": [[1.5, -2.0]]}));
//! ```

use std::collections::BTreeMap;

use lcmgen::{Dim, Primitive, TypeRef, TypeSet};
use lcmtypes::wire::{self, Json, Map, Reader, Value};
use lcmtypes::FieldProblem;

/// How deep structs may nest in one message (only recursive types, such as a tree whose nodes
/// hold their children, get there). lcm-gen's Python cannot encode much deeper either: it
/// recurses once per level, against Python's limit of 1000 frames.
pub const MAX_NESTING: usize = 1000;

/// One struct, ready to decode.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    pub name: String,
    pub fingerprint: u64,
    members: Vec<MemberLayout>,
}

#[derive(Debug, Clone)]
struct MemberLayout {
    name: String,
    elem: Elem,
    dims: Vec<DimLayout>,
    /// Smallest encoded size of one scalar of `elem` (variable arrays inside it empty).
    base_min: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Elem {
    Prim(Primitive),
    Struct(usize),
}

#[derive(Debug, Clone, Copy)]
enum DimLayout {
    Fixed(usize),
    /// The index of the length member in the same struct.
    Var(usize),
}

/// A checked set of types with their layouts.
#[derive(Debug, Clone)]
pub(crate) struct Table {
    pub set: TypeSet,
    pub types: Vec<Layout>,
}

/// Where decoding failed, below the message's type: the field path and what was wrong.
#[derive(Debug)]
pub(crate) struct Fail {
    pub field: String,
    pub kind: FailKind,
}

#[derive(Debug)]
pub(crate) enum FailKind {
    Problem(FieldProblem),
    TooDeep,
}

impl Fail {
    fn within(mut self, member: &str) -> Fail {
        self.field =
            if self.field.is_empty() { member.to_string() } else { format!("{member}.{}", self.field) };
        self
    }
}

impl From<FieldProblem> for Fail {
    fn from(p: FieldProblem) -> Fail {
        Fail { field: String::new(), kind: FailKind::Problem(p) }
    }
}

impl Table {
    /// Resolves every struct of `set` (which lcmgen has checked: every nested type and length
    /// member exists).
    pub fn new(set: TypeSet) -> Table {
        let by_name: BTreeMap<String, usize> =
            set.structs().enumerate().map(|(i, s)| (s.name.full(), i)).collect();
        let types = set
            .structs()
            .map(|s| Layout {
                name: s.name.full(),
                fingerprint: set.fingerprint(&s.name.full()).unwrap_or(0),
                members: s
                    .members
                    .iter()
                    .map(|m| MemberLayout {
                        name: m.name.clone(),
                        elem: match &m.ty {
                            TypeRef::Primitive(p) => Elem::Prim(*p),
                            TypeRef::User(q) => Elem::Struct(by_name.get(&q.full()).copied().unwrap_or(0)),
                        },
                        dims: m
                            .dims
                            .iter()
                            .map(|d| match d {
                                Dim::Fixed { size, .. } => DimLayout::Fixed(*size),
                                Dim::Variable { member } => DimLayout::Var(
                                    s.members.iter().position(|x| &x.name == member).unwrap_or(0),
                                ),
                            })
                            .collect(),
                        base_min: set.min_wire_size(&m.ty),
                    })
                    .collect(),
            })
            .collect();
        Table { set, types }
    }

    /// Decodes the fields of struct `idx` (no fingerprint) at nesting `depth`.
    pub fn decode_struct(&self, idx: usize, r: &mut Reader<'_>, depth: usize) -> Result<Value, Fail> {
        if depth >= MAX_NESTING {
            return Err(Fail { field: String::new(), kind: FailKind::TooDeep });
        }
        let t = &self.types[idx];
        // The values of the scalar integer members read so far: the lengths of later arrays.
        let mut ints = vec![0i64; t.members.len()];
        let mut o = Map::new();
        for (i, m) in t.members.iter().enumerate() {
            let v = self.decode_member(m, 0, &ints, r, depth).map_err(|f| f.within(&m.name))?;
            if m.dims.is_empty() {
                if let (Elem::Prim(p), Some(x)) = (m.elem, v.as_i64()) {
                    if p.is_dimension_type() {
                        ints[i] = x;
                    }
                }
            }
            o.insert(m.name.clone(), v);
        }
        Ok(Value::Object(o))
    }

    fn decode_member(
        &self,
        m: &MemberLayout,
        level: usize,
        ints: &[i64],
        r: &mut Reader<'_>,
        depth: usize,
    ) -> Result<Value, Fail> {
        let Some(dim) = m.dims.get(level) else {
            return self.scalar(m.elem, r, depth);
        };
        let count = match *dim {
            DimLayout::Fixed(n) => n,
            DimLayout::Var(j) => wire::length(ints[j])?,
        };
        let inner: Vec<i64> = m.dims[level + 1..]
            .iter()
            .map(|d| match *d {
                DimLayout::Fixed(n) => n as i64,
                DimLayout::Var(j) => ints[j],
            })
            .collect();
        r.check_count(count, wire::elem_min(&inner, m.base_min))?;
        if level + 1 == m.dims.len() && m.elem == Elem::Prim(Primitive::Byte) {
            return Ok(r.bytes(count)?.to_json_value());
        }
        let mut v = Vec::with_capacity(count);
        for _ in 0..count {
            v.push(self.decode_member(m, level + 1, ints, r, depth)?);
        }
        Ok(Value::Array(v))
    }

    fn scalar(&self, elem: Elem, r: &mut Reader<'_>, depth: usize) -> Result<Value, Fail> {
        let p = match elem {
            Elem::Struct(j) => return self.decode_struct(j, r, depth + 1),
            Elem::Prim(p) => p,
        };
        Ok(match p {
            Primitive::Int8 => r.i8()?.to_json_value(),
            Primitive::Int16 => r.i16()?.to_json_value(),
            Primitive::Int32 => r.i32()?.to_json_value(),
            Primitive::Int64 => r.i64()?.to_json_value(),
            Primitive::Byte => r.u8()?.to_json_value(),
            Primitive::Float => r.f32()?.to_json_value(),
            Primitive::Double => r.f64()?.to_json_value(),
            Primitive::String => Value::String(r.string()?),
            Primitive::Boolean => r.boolean()?.to_json_value(),
        })
    }
}
