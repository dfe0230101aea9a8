//! JSON Schemas of LCM types, for the JSON that [`crate::TypeDb::decode`] produces: what MCAP
//! files carry per channel (`jsonschema` schema encoding), so that Foxglove, Lichtblick or
//! PlotJuggler know every field's type.
//!
//! A struct is an object with every member required and no others; an array a list (fixed
//! dimensions with `minItems` = `maxItems`); integers carry their range; floats may be `null`
//! (a non-finite value); a byte array is a list of integers 0..=255. Nested types are inlined;
//! a recursive type refers back to itself with `$ref` into `$defs`.
//!
//! ```
//! let set = lcmgen::TypeSet::from_sources(&[("a.lcm", "package p; struct a_t { int8_t n; float x[n]; }")]).unwrap();
//! let s = lcm_typedb::schema::json_schema(&set, "p.a_t").unwrap();
//! assert_eq!(s["properties"]["x"]["items"]["type"], serde_json::json!(["number", "null"]));
//! assert_eq!(s["properties"]["n"]["maximum"], 127);
//! ```

use lcmgen::{Dim, Member, Primitive, Struct, TypeRef, TypeSet};
use serde_json::{json, Map, Value};

/// The JSON Schema (draft 2020-12) of type `name` of `set`, or `None` if the set lacks it.
pub fn json_schema(set: &TypeSet, name: &str) -> Option<Value> {
    let s = set.get(name)?;
    let mut defs = Map::new();
    let mut stack = Vec::new();
    let mut root = object(set, s, &mut stack, &mut defs);
    let o = root.as_object_mut().expect("an object schema");
    o.insert("$schema".into(), json!("https://json-schema.org/draft/2020-12/schema"));
    o.insert("title".into(), json!(name));
    let fp = set.fingerprint(name).unwrap_or(0);
    let mut description = format!("LCM type {name}, fingerprint 0x{fp:016x}");
    if let Some(c) = &s.comment {
        description = format!("{description}: {c}");
    }
    o.insert("description".into(), json!(description));
    if !defs.is_empty() {
        o.insert("$defs".into(), Value::Object(defs));
    }
    Some(root)
}

fn object(set: &TypeSet, s: &Struct, stack: &mut Vec<String>, defs: &mut Map<String, Value>) -> Value {
    stack.push(s.name.full());
    let mut props = Map::new();
    for m in &s.members {
        let mut p = member(set, m, 0, stack, defs);
        if let (Some(c), Some(o)) = (&m.comment, p.as_object_mut()) {
            o.insert("description".into(), json!(c));
        }
        props.insert(m.name.clone(), p);
    }
    stack.pop();
    let required: Vec<&str> = s.members.iter().map(|m| m.name.as_str()).collect();
    json!({"type": "object", "properties": props, "required": required, "additionalProperties": false})
}

fn member(
    set: &TypeSet,
    m: &Member,
    level: usize,
    stack: &mut Vec<String>,
    defs: &mut Map<String, Value>,
) -> Value {
    let Some(d) = m.dims.get(level) else {
        return scalar(set, &m.ty, stack, defs);
    };
    let items = member(set, m, level + 1, stack, defs);
    match d {
        Dim::Fixed { size, .. } => {
            json!({"type": "array", "items": items, "minItems": size, "maxItems": size})
        }
        Dim::Variable { member } => json!({
            "type": "array",
            "items": items,
            "description": format!("as many as `{member}`"),
        }),
    }
}

fn scalar(set: &TypeSet, ty: &TypeRef, stack: &mut Vec<String>, defs: &mut Map<String, Value>) -> Value {
    let int = |lo: i64, hi: i64| json!({"type": "integer", "minimum": lo, "maximum": hi});
    match ty {
        TypeRef::Primitive(p) => match p {
            Primitive::Int8 => int(i8::MIN.into(), i8::MAX.into()),
            Primitive::Int16 => int(i16::MIN.into(), i16::MAX.into()),
            Primitive::Int32 => int(i32::MIN.into(), i32::MAX.into()),
            Primitive::Int64 => int(i64::MIN, i64::MAX),
            Primitive::Byte => int(0, 255),
            Primitive::Float | Primitive::Double => json!({"type": ["number", "null"]}),
            Primitive::String => json!({"type": "string"}),
            Primitive::Boolean => json!({"type": "boolean"}),
        },
        TypeRef::User(q) => {
            let name = q.full();
            let Some(s) = set.get(&name) else {
                return json!({"type": "object"});
            };
            if stack.contains(&name) {
                if !defs.contains_key(&name) {
                    // a placeholder first, so that the recursion below stops at the reference
                    defs.insert(name.clone(), Value::Null);
                    let def = object(set, s, &mut Vec::new(), defs);
                    defs.insert(name.clone(), def);
                }
                return json!({"$ref": format!("#/$defs/{name}")});
            }
            object(set, s, stack, defs)
        }
    }
}
