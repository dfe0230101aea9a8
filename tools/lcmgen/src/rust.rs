//! The Rust emitter: one Rust struct per LCM struct, with its constants, an implementation of the
//! runtime's `LcmMessage` and `wire::Json` traits, and (optionally) a registry over the set.
//!
//! Naming: package `a.b` becomes module `a::b`; struct `joint_state_t` becomes `JointState`
//! (a trailing `_t` dropped, then CamelCase); fields keep their LCM names (Rust keywords as raw
//! identifiers, `r#type`); constants become associated constants (`JointCommand::POSITION`).
//! Fixed dimensions become arrays `[T; N]` (the size is part of the type, so a wrong-sized value
//! cannot be built), variable dimensions `Vec<T>` whose length `encode` checks against the
//! length member; `x[n][3]` is `Vec<[f64; 3]>`.
//!
//! The emitted code calls a small runtime whose path is [`Options::runtime`]: `LcmMessage`,
//! `DecodeError`, `EncodeError` and the `wire` module (`Reader`, `Writer`, `Json`, helpers), as
//! the `lcmtypes` crate provides them.
//!
//! ```
//! let set = lcmgen::TypeSet::from_sources(&[("a.lcm", "package p; struct point_t { double x[3]; }")]).unwrap();
//! let code = lcmgen::rust::emit(&set, &lcmgen::rust::Options::default()).unwrap();
//! assert!(code.contains("pub struct Point"));
//! ```

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::ast::{ConstValue, Dim, Member, Primitive, Struct, TypeRef};
use crate::{Error, TypeSet};

/// Where the emitted code lives and what it refers to.
#[derive(Debug, Clone)]
pub struct Options {
    /// Path of the module the code is `include!`d into (`crate`, `crate::fixtures`).
    pub root: String,
    /// Path of the runtime (`LcmMessage`, `DecodeError`, `EncodeError`, `wire`).
    pub runtime: String,
    /// Also emit `all_types`, `type_name_of`, `decode_any` and `encode_json` at the root.
    pub registry: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options { root: "crate".to_string(), runtime: "crate".to_string(), registry: true }
    }
}

const KEYWORDS: &[&str] = &[
    "as", "break", "const", "continue", "else", "enum", "extern", "false", "fn", "for", "if", "impl", "in",
    "let", "loop", "match", "mod", "move", "mut", "pub", "ref", "return", "static", "struct", "trait",
    "true", "type", "unsafe", "use", "where", "while", "async", "await", "dyn", "abstract", "become", "box",
    "do", "final", "macro", "override", "priv", "typeof", "unsized", "virtual", "yield", "try", "gen",
];
/// Keywords that cannot be raw identifiers.
const NOT_RAW: &[&str] = &["self", "Self", "super", "crate", "_"];

/// A Rust identifier for an LCM field, constant or package segment.
pub fn rust_ident(name: &str) -> String {
    if NOT_RAW.contains(&name) {
        format!("{name}_")
    } else if KEYWORDS.contains(&name) {
        format!("r#{name}")
    } else {
        name.to_string()
    }
}

/// The Rust type name of an LCM struct: `joint_state_t` → `JointState`, `example_t` → `Example`.
pub fn rust_type_name(lcm_name: &str) -> String {
    let base = match lcm_name.strip_suffix("_t") {
        Some(b) if !b.is_empty() && !b.ends_with('_') => b,
        _ => lcm_name,
    };
    let mut out = String::new();
    for part in base.split('_').filter(|p| !p.is_empty()) {
        let mut cs = part.chars();
        if let Some(c) = cs.next() {
            out.push(c.to_ascii_uppercase());
            out.extend(cs);
        }
    }
    if out.is_empty() || out.starts_with(|c: char| c.is_ascii_digit()) {
        out.insert(0, 'T');
    }
    if out == "Self" {
        out.push('_');
    }
    out
}

fn module_path(package: &str) -> Vec<String> {
    if package.is_empty() {
        Vec::new()
    } else {
        package.split('.').map(rust_ident).collect()
    }
}

struct Emitter<'a> {
    set: &'a TypeSet,
    opt: &'a Options,
}

impl Emitter<'_> {
    fn rt(&self) -> &str {
        &self.opt.runtime
    }

    fn type_path(&self, q: &crate::QualifiedName) -> String {
        let mut p = vec![self.opt.root.clone()];
        p.extend(module_path(&q.package));
        p.push(rust_type_name(&q.name));
        p.join("::")
    }

    fn scalar_type(&self, ty: &TypeRef) -> String {
        match ty {
            TypeRef::Primitive(p) => match p {
                Primitive::Int8 => "i8".into(),
                Primitive::Int16 => "i16".into(),
                Primitive::Int32 => "i32".into(),
                Primitive::Int64 => "i64".into(),
                Primitive::Byte => "u8".into(),
                Primitive::Float => "f32".into(),
                Primitive::Double => "f64".into(),
                Primitive::String => "::std::string::String".into(),
                Primitive::Boolean => "bool".into(),
            },
            TypeRef::User(q) => self.type_path(q),
        }
    }

    fn member_type(&self, m: &Member) -> String {
        let mut t = self.scalar_type(&m.ty);
        for d in m.dims.iter().rev() {
            t = match d {
                Dim::Fixed { size, .. } => format!("[{t}; {size}]"),
                Dim::Variable { .. } => format!("::std::vec::Vec<{t}>"),
            };
        }
        t
    }

    /// `expr` of the length member `member` as an i64 (no cast if it already is one).
    fn as_i64(s: &Struct, member: &str, expr: &str) -> String {
        match s.member(member).map(|m| &m.ty) {
            Some(TypeRef::Primitive(Primitive::Int64)) => expr.to_string(),
            _ => format!("i64::from({expr})"),
        }
    }

    fn default_expr(&self, m: &Member, level: usize) -> String {
        if level == m.dims.len() {
            return match &m.ty {
                TypeRef::Primitive(Primitive::String) => "::std::string::String::new()".into(),
                TypeRef::Primitive(Primitive::Boolean) => "false".into(),
                TypeRef::Primitive(Primitive::Float | Primitive::Double) => "0.0".into(),
                TypeRef::Primitive(_) => "0".into(),
                TypeRef::User(q) => format!("<{} as ::core::default::Default>::default()", self.type_path(q)),
            };
        }
        match &m.dims[level] {
            Dim::Variable { .. } => "::std::vec::Vec::new()".into(),
            Dim::Fixed { .. } => format!("::core::array::from_fn(|_| {})", self.default_expr(m, level + 1)),
        }
    }

    fn emit_encode(&self, out: &mut String, s: &Struct, m: &Member, expr: &str, level: usize, indent: usize) {
        let pad = "    ".repeat(indent);
        let rt = self.rt();
        let tn = s.name.full();
        if level == m.dims.len() {
            let line = match &m.ty {
                TypeRef::Primitive(p) => match p {
                    Primitive::Int8 => format!("w.i8(*{expr});"),
                    Primitive::Int16 => format!("w.i16(*{expr});"),
                    Primitive::Int32 => format!("w.i32(*{expr});"),
                    Primitive::Int64 => format!("w.i64(*{expr});"),
                    Primitive::Byte => format!("w.u8(*{expr});"),
                    Primitive::Float => format!("w.f32(*{expr});"),
                    Primitive::Double => format!("w.f64(*{expr});"),
                    Primitive::Boolean => format!("w.boolean(*{expr});"),
                    Primitive::String => {
                        format!("w.string({expr}).map_err(|at| {rt}::EncodeError::StringHasNul {{ type_name: {tn:?}, field: {:?}.into(), at }})?;", m.name)
                    }
                },
                TypeRef::User(q) => format!(
                    "<{} as {rt}::LcmMessage>::encode_body({expr}, w).map_err(|e| e.within({tn:?}, {:?}))?;",
                    self.type_path(q),
                    m.name
                ),
            };
            let _ = writeln!(out, "{pad}{line}");
            return;
        }
        if let Dim::Variable { member } = &m.dims[level] {
            let len = Self::as_i64(s, member, &format!("self.{}", rust_ident(member)));
            let _ = writeln!(out, "{pad}if {len} < 0 || {expr}.len() as u64 != {len} as u64 {{");
            let _ = writeln!(
                out,
                "{pad}    return Err({rt}::EncodeError::LengthMismatch {{ type_name: {tn:?}, field: {:?}.into(), length_field: {member:?}, expected: {len}, actual: {expr}.len() }});",
                m.name
            );
            let _ = writeln!(out, "{pad}}}");
        }
        if level + 1 == m.dims.len() && m.ty == TypeRef::Primitive(Primitive::Byte) {
            let _ = writeln!(out, "{pad}w.bytes(&{expr}[..]);");
            return;
        }
        let var = format!("e{level}");
        let _ = writeln!(out, "{pad}for {var} in {expr}.iter() {{");
        self.emit_encode(out, s, m, &var, level + 1, indent + 1);
        let _ = writeln!(out, "{pad}}}");
    }

    /// An expression (a block) that reads the value of `m` from dimension `level` inward.
    fn decode_expr(&self, s: &Struct, m: &Member, level: usize, indent: usize) -> String {
        let rt = self.rt();
        let tn = s.name.full();
        let fe = format!("|p| {rt}::DecodeError::field({tn:?}, {:?}, p)", m.name);
        if level == m.dims.len() {
            return match &m.ty {
                TypeRef::Primitive(p) => {
                    let f = match p {
                        Primitive::Int8 => "i8",
                        Primitive::Int16 => "i16",
                        Primitive::Int32 => "i32",
                        Primitive::Int64 => "i64",
                        Primitive::Byte => "u8",
                        Primitive::Float => "f32",
                        Primitive::Double => "f64",
                        Primitive::Boolean => "boolean",
                        Primitive::String => "string",
                    };
                    format!("r.{f}().map_err({fe})?")
                }
                TypeRef::User(q) => format!(
                    "<{} as {rt}::LcmMessage>::decode_body(r).map_err(|e| e.within({tn:?}, {:?}))?",
                    self.type_path(q),
                    m.name
                ),
            };
        }
        let pad = "    ".repeat(indent);
        let count = match &m.dims[level] {
            Dim::Fixed { size, .. } => format!("{size}usize"),
            Dim::Variable { member } => format!(
                "{rt}::wire::length({}).map_err({fe})?",
                Self::as_i64(s, member, &format!("f_{member}"))
            ),
        };
        let inner_dims: Vec<String> = m.dims[level + 1..]
            .iter()
            .map(|d| match d {
                Dim::Fixed { size, .. } => format!("{size}i64"),
                Dim::Variable { member } => Self::as_i64(s, member, &format!("f_{member}")),
            })
            .collect();
        let base = self.set.min_wire_size(&m.ty);
        let elem_min = format!("{rt}::wire::elem_min(&[{}], {base})", inner_dims.join(", "));
        let n = format!("n{level}");
        let v = format!("v{level}");
        let mut b = String::new();
        let _ = writeln!(b, "{{");
        let _ = writeln!(b, "{pad}    let {n} = {count};");
        let _ = writeln!(b, "{pad}    r.check_count({n}, {elem_min}).map_err({fe})?;");
        let bytes = level + 1 == m.dims.len() && m.ty == TypeRef::Primitive(Primitive::Byte);
        if bytes {
            if let Dim::Variable { .. } = &m.dims[level] {
                let _ = writeln!(b, "{pad}    r.bytes({n}).map_err({fe})?");
                let _ = write!(b, "{pad}}}");
                return b;
            }
            let _ = writeln!(b, "{pad}    let {v} = r.bytes({n}).map_err({fe})?;");
        } else {
            let inner = self.decode_expr(s, m, level + 1, indent + 2);
            let _ = writeln!(b, "{pad}    let mut {v} = ::std::vec::Vec::with_capacity({n});");
            let _ = writeln!(b, "{pad}    for _ in 0..{n} {{");
            let _ = writeln!(b, "{pad}        {v}.push({inner});");
            let _ = writeln!(b, "{pad}    }}");
        }
        match &m.dims[level] {
            Dim::Fixed { .. } => {
                let _ = writeln!(b, "{pad}    {rt}::wire::into_array({v}).map_err({fe})?");
            }
            Dim::Variable { .. } => {
                let _ = writeln!(b, "{pad}    {v}");
            }
        }
        let _ = write!(b, "{pad}}}");
        b
    }

    fn doc(out: &mut String, pad: &str, text: &str) {
        for line in text.lines() {
            let _ = writeln!(out, "{pad}#[doc = {:?}]", format!(" {line}"));
        }
    }

    fn emit_struct(&self, out: &mut String, s: &Struct, indent: usize) {
        let pad = "    ".repeat(indent);
        let rt = self.rt();
        let name = rust_type_name(&s.name.name);
        let tn = s.name.full();
        let fp = self.set.fingerprint(&tn).unwrap_or(0);
        if let Some(c) = &s.comment {
            Self::doc(out, &pad, c);
            Self::doc(out, &pad, "");
        }
        Self::doc(
            out,
            &pad,
            &format!("LCM type `{tn}` (fingerprint `0x{fp:016x}`), generated from `{}`.", s.pos.file),
        );
        let _ = writeln!(out, "{pad}#[derive(Debug, Clone, PartialEq)]");
        let _ = writeln!(out, "{pad}#[allow(non_snake_case)]");
        let _ = writeln!(out, "{pad}pub struct {name} {{");
        for m in &s.members {
            if let Some(c) = &m.comment {
                Self::doc(out, &format!("{pad}    "), c);
            }
            let _ = writeln!(out, "{pad}    pub {}: {},", rust_ident(&m.name), self.member_type(m));
        }
        let _ = writeln!(out, "{pad}}}\n");

        // constants
        if !s.constants.is_empty() {
            let _ = writeln!(out, "{pad}#[allow(non_upper_case_globals)]");
            let _ = writeln!(out, "{pad}impl {name} {{");
            for c in &s.constants {
                if let Some(doc) = &c.comment {
                    Self::doc(out, &format!("{pad}    "), doc);
                }
                Self::doc(
                    out,
                    &format!("{pad}    "),
                    &format!("`{} {} = {}` in the .lcm file.", c.ty.lcm_name(), c.name, c.text),
                );
                let (ty, value) = match (c.ty, c.value) {
                    (Primitive::Float, ConstValue::Float(v)) => ("f32", float_literal(v, "f32")),
                    (_, ConstValue::Float(v)) => ("f64", float_literal(v, "f64")),
                    (p, ConstValue::Int(v)) => {
                        let t = match p {
                            Primitive::Int8 => "i8",
                            Primitive::Int16 => "i16",
                            Primitive::Int32 => "i32",
                            _ => "i64",
                        };
                        (t, if v == i64::MIN { "i64::MIN".to_string() } else { v.to_string() })
                    }
                };
                let _ = writeln!(out, "{pad}    pub const {}: {ty} = {value};", rust_ident(&c.name));
            }
            let _ = writeln!(out, "{pad}}}\n");
        }

        // Default: zeros, empty strings and empty variable arrays (a consistent, encodable value)
        let _ = writeln!(out, "{pad}#[allow(clippy::derivable_impls)]");
        let _ = writeln!(out, "{pad}impl ::core::default::Default for {name} {{");
        let _ = writeln!(out, "{pad}    fn default() -> Self {{");
        let _ = writeln!(out, "{pad}        Self {{");
        for m in &s.members {
            let _ = writeln!(out, "{pad}            {}: {},", rust_ident(&m.name), self.default_expr(m, 0));
        }
        let _ = writeln!(out, "{pad}        }}");
        let _ = writeln!(out, "{pad}    }}");
        let _ = writeln!(out, "{pad}}}\n");

        // LcmMessage
        let _ = writeln!(out, "{pad}impl {rt}::LcmMessage for {name} {{");
        let _ = writeln!(out, "{pad}    const TYPE_NAME: &'static str = {tn:?};");
        let _ = writeln!(out, "{pad}    const FINGERPRINT: u64 = 0x{fp:016x};");
        let _ = writeln!(out, "{pad}    #[allow(unused_variables)]");
        let _ = writeln!(out, "{pad}    fn encode_body(&self, w: &mut {rt}::wire::Writer) -> ::core::result::Result<(), {rt}::EncodeError> {{");
        for m in &s.members {
            let _ = writeln!(out, "{pad}        let m_{} = &self.{};", m.name, rust_ident(&m.name));
            self.emit_encode(out, s, m, &format!("m_{}", m.name), 0, indent + 2);
        }
        let _ = writeln!(out, "{pad}        Ok(())");
        let _ = writeln!(out, "{pad}    }}");
        let _ = writeln!(out, "{pad}    #[allow(unused_variables)]");
        let _ = writeln!(
            out,
            "{pad}    fn decode_body(r: &mut {rt}::wire::Reader<'_>) -> ::core::result::Result<Self, {rt}::DecodeError> {{"
        );
        for m in &s.members {
            let _ = writeln!(
                out,
                "{pad}        let f_{}: {} = {};",
                m.name,
                self.member_type(m),
                self.decode_expr(s, m, 0, indent + 2)
            );
        }
        let _ = writeln!(out, "{pad}        Ok(Self {{");
        for m in &s.members {
            let _ = writeln!(out, "{pad}            {}: f_{},", rust_ident(&m.name), m.name);
        }
        let _ = writeln!(out, "{pad}        }})");
        let _ = writeln!(out, "{pad}    }}");
        let _ = writeln!(out, "{pad}    fn to_json(&self) -> {rt}::wire::Value {{");
        let _ = writeln!(out, "{pad}        {rt}::wire::Json::to_json_value(self)");
        let _ = writeln!(out, "{pad}    }}");
        let _ = writeln!(
            out,
            "{pad}    fn from_json(v: &{rt}::wire::Value) -> ::core::result::Result<Self, {rt}::EncodeError> {{"
        );
        let _ = writeln!(
            out,
            "{pad}        <Self as {rt}::wire::Json>::from_json_value(v).map_err(|p| {rt}::EncodeError::Json {{ type_name: {tn:?}.into(), path: p.path, problem: p.problem }})"
        );
        let _ = writeln!(out, "{pad}    }}");
        let _ = writeln!(out, "{pad}}}\n");

        // Json (also used when the type is nested in another)
        let _ = writeln!(out, "{pad}impl {rt}::wire::Json for {name} {{");
        let _ = writeln!(out, "{pad}    fn to_json_value(&self) -> {rt}::wire::Value {{");
        let _ = writeln!(out, "{pad}        #[allow(unused_mut)]");
        let _ = writeln!(out, "{pad}        let mut o = {rt}::wire::Map::new();");
        for m in &s.members {
            let _ = writeln!(
                out,
                "{pad}        o.insert({:?}.into(), {rt}::wire::Json::to_json_value(&self.{}));",
                m.name,
                rust_ident(&m.name)
            );
        }
        let _ = writeln!(out, "{pad}        {rt}::wire::Value::Object(o)");
        let _ = writeln!(out, "{pad}    }}");
        let _ = writeln!(
            out,
            "{pad}    fn from_json_value(v: &{rt}::wire::Value) -> ::core::result::Result<Self, {rt}::wire::JsonProblem> {{"
        );
        let fields: Vec<String> = s.members.iter().map(|m| format!("{:?}", m.name)).collect();
        let _ = writeln!(out, "{pad}        #[allow(unused_variables)]");
        let _ = writeln!(out, "{pad}        let o = {rt}::wire::json_object(v, &[{}])?;", fields.join(", "));
        let _ = writeln!(out, "{pad}        Ok(Self {{");
        for m in &s.members {
            let _ = writeln!(
                out,
                "{pad}            {}: {rt}::wire::json_field(o, {:?})?,",
                rust_ident(&m.name),
                m.name
            );
        }
        let _ = writeln!(out, "{pad}        }})");
        let _ = writeln!(out, "{pad}    }}");
        let _ = writeln!(out, "{pad}}}\n");
    }

    fn emit_registry(&self, out: &mut String, types: &[(String, u64, String)]) {
        let rt = self.rt();
        let _ = writeln!(out, "/// `(LCM type name, fingerprint)` of every generated type, sorted by name.");
        let _ = writeln!(out, "pub fn all_types() -> &'static [(&'static str, u64)] {{");
        let _ = writeln!(out, "    &[");
        for (n, fp, _) in types {
            let _ = writeln!(out, "        ({n:?}, 0x{fp:016x}),");
        }
        let _ = writeln!(out, "    ]");
        let _ = writeln!(out, "}}\n");
        let _ = writeln!(
            out,
            "/// The LCM type name that carries `fingerprint`, if it is one of the generated types."
        );
        let _ =
            writeln!(out, "pub fn type_name_of(fingerprint: u64) -> ::core::option::Option<&'static str> {{");
        let _ = writeln!(out, "    all_types().iter().find(|(_, f)| *f == fingerprint).map(|(n, _)| *n)");
        let _ = writeln!(out, "}}\n");
        let _ = writeln!(out, "/// Decodes a message of any generated type, chosen by its fingerprint, into");
        let _ = writeln!(out, "/// `(type name, JSON of its fields)`.");
        let _ = writeln!(
            out,
            "pub fn decode_any(bytes: &[u8]) -> ::core::result::Result<(&'static str, {rt}::wire::Value), {rt}::DecodeError> {{"
        );
        let _ = writeln!(out, "    let fingerprint = {rt}::wire::peek_fingerprint(bytes)?;");
        let _ = writeln!(out, "    match fingerprint {{");
        for (n, fp, path) in types {
            let _ = writeln!(
                out,
                "        0x{fp:016x} => Ok(({n:?}, {rt}::LcmMessage::to_json(&<{path} as {rt}::LcmMessage>::decode(bytes)?))),"
            );
        }
        let _ = writeln!(
            out,
            "        found => Err({rt}::DecodeError::UnknownFingerprint {{ found, known: {} }}),",
            types.len()
        );
        let _ = writeln!(out, "    }}");
        let _ = writeln!(out, "}}\n");
        let _ = writeln!(
            out,
            "/// Builds a message of the named type from JSON (as `decode_any` returns it) and encodes it."
        );
        let _ = writeln!(
            out,
            "pub fn encode_json(type_name: &str, value: &{rt}::wire::Value) -> ::core::result::Result<::std::vec::Vec<u8>, {rt}::EncodeError> {{"
        );
        let _ = writeln!(out, "    match type_name {{");
        for (n, _, path) in types {
            let _ = writeln!(
                out,
                "        {n:?} => {rt}::LcmMessage::encode(&<{path} as {rt}::LcmMessage>::from_json(value)?),"
            );
        }
        let _ = writeln!(out, "        other => Err({rt}::EncodeError::UnknownType(other.into())),");
        let _ = writeln!(out, "    }}");
        let _ = writeln!(out, "}}\n");
    }
}

fn float_literal(v: f64, ty: &str) -> String {
    if v.is_nan() {
        format!("{ty}::NAN")
    } else if v == f64::INFINITY {
        format!("{ty}::INFINITY")
    } else if v == f64::NEG_INFINITY {
        format!("{ty}::NEG_INFINITY")
    } else if ty == "f32" {
        format!("{:?}_f32", v as f32)
    } else {
        format!("{v:?}_f64")
    }
}

/// A tree of package modules, so that `a.b` and `a.c` share the module `a`.
#[derive(Default)]
struct ModTree<'a> {
    structs: Vec<&'a Struct>,
    children: BTreeMap<String, ModTree<'a>>,
}

/// Emits Rust source for every struct of `set` (and the registry, if `opt.registry`).
pub fn emit(set: &TypeSet, opt: &Options) -> Result<String, Error> {
    if opt.registry {
        set.check_unique_fingerprints()?;
    }
    let e = Emitter { set, opt };
    let mut tree = ModTree::default();
    let mut seen: BTreeMap<String, &Struct> = BTreeMap::new();
    for s in set.structs() {
        let mods = module_path(&s.name.package);
        let key = format!("{}::{}", mods.join("::"), rust_type_name(&s.name.name));
        if let Some(other) = seen.get(&key) {
            return Err(Error::Emit {
                pos: s.pos.clone(),
                message: format!(
                    "`{}` and `{}` both map to the Rust name `{key}`: rename one",
                    other.name.full(),
                    s.name.full()
                ),
            });
        }
        seen.insert(key, s);
        let mut node = &mut tree;
        for m in mods {
            node = node.children.entry(m).or_default();
        }
        node.structs.push(s);
    }
    let mut out = String::new();
    let _ = writeln!(out, "// Generated by lcmgen from: {}. Do not edit.\n", set.files().join(", "));
    fn walk(e: &Emitter<'_>, out: &mut String, node: &ModTree<'_>, indent: usize, package: &str) {
        for s in &node.structs {
            e.emit_struct(out, s, indent);
        }
        for (name, child) in &node.children {
            let pad = "    ".repeat(indent);
            let pkg = if package.is_empty() {
                name.trim_start_matches("r#").to_string()
            } else {
                format!("{package}.{}", name.trim_start_matches("r#"))
            };
            let _ = writeln!(out, "{pad}#[doc = {:?}]", format!(" LCM package `{pkg}`."));
            let _ = writeln!(out, "{pad}pub mod {name} {{");
            walk(e, out, child, indent + 1, &pkg);
            let _ = writeln!(out, "{pad}}}\n");
        }
    }
    walk(&e, &mut out, &tree, 0, "");
    if opt.registry {
        let types: Vec<(String, u64, String)> = set
            .structs()
            .map(|s| (s.name.full(), set.fingerprint(&s.name.full()).unwrap_or(0), e.type_path(&s.name)))
            .collect();
        e.emit_registry(&mut out, &types);
    }
    Ok(out)
}
