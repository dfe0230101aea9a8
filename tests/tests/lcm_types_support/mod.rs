//! Shared helpers of the `lcm_types_*` tests: where Python and lcm-gen are, generating lcm-gen's
//! Python types, running `tests/python/lcm_crosscheck.py`, and seeded sample values of any type.
//!
//! Python is `$CDSP_PYTHON`, else `<workspace>/.venv/bin/python` (with PyPI `lcm==1.5.3`, whose
//! `lcm-gen` 1.5.3 sits beside it); Debian's lcm-gen 1.3.1 is `$LCM_GEN`, else `lcm-gen` on the
//! PATH. A missing tool fails the test with what to run: these checks are never skipped.

#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use lcmgen::{Dim, Primitive, TypeRef, TypeSet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Map, Value};

pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ is inside the workspace").to_path_buf()
}

/// The directories whose types are compiled into `lcmtypes` (and `lcmtypes::fixtures`).
pub fn compiled_dirs() -> Vec<PathBuf> {
    let w = workspace();
    vec![w.join("lcmtypes/lcm"), w.join("tests/fixtures/lcm")]
}

/// Every directory of .lcm files the cross-checks cover.
pub fn all_dirs() -> Vec<PathBuf> {
    let mut d = compiled_dirs();
    d.push(workspace().join("tests/fixtures/lcm_fingerprint_only"));
    d
}

pub fn lcm_files(dirs: &[PathBuf]) -> Vec<PathBuf> {
    dirs.iter().flat_map(|d| lcmgen::find_lcm_files(d).unwrap_or_else(|e| panic!("{e}"))).collect()
}

pub fn type_set(dirs: &[PathBuf]) -> TypeSet {
    let refs: Vec<&Path> = dirs.iter().map(PathBuf::as_path).collect();
    TypeSet::load_dirs(&refs).unwrap_or_else(|e| panic!("{e}"))
}

pub fn python() -> PathBuf {
    let p = match std::env::var_os("CDSP_PYTHON") {
        Some(p) => PathBuf::from(p),
        None => workspace().join(".venv/bin/python"),
    };
    assert!(
        p.exists(),
        "Python for the LCM cross-checks not found at {} (set CDSP_PYTHON, or run tools/test (it creates .venv))",
        p.display()
    );
    p
}

/// lcm-gen 1.5.3 from PyPI's `lcm` package, beside the Python interpreter.
pub fn lcm_gen_pypi() -> PathBuf {
    let py = python();
    let g = py.parent().expect("python has a directory").join("lcm-gen");
    assert!(
        g.exists(),
        "lcm-gen of PyPI's lcm==1.5.3 not found at {}: run tools/test (it creates .venv)",
        g.display()
    );
    g
}

/// Debian's lcm-gen 1.3.1 (`liblcm-bin`).
pub fn lcm_gen_debian() -> PathBuf {
    if let Some(p) = std::env::var_os("LCM_GEN") {
        return PathBuf::from(p);
    }
    let path = std::env::var_os("PATH").unwrap_or_default();
    for d in std::env::split_paths(&path) {
        let c = d.join("lcm-gen");
        if c.exists() && !c.starts_with(workspace().join(".venv")) {
            return c;
        }
    }
    panic!("Debian's lcm-gen not found on PATH (set LCM_GEN, or install liblcm-bin: run tools/test)");
}

pub fn run(cmd: &mut Command) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("cannot run {cmd:?}: {e}"));
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("UTF-8 output")
}

/// Runs `lcm_gen` with `args` (e.g. `-p --ppath DIR`) over every .lcm file of `dirs`.
pub fn lcm_gen(lcm_gen: &Path, args: &[&str], dirs: &[PathBuf]) {
    let mut c = Command::new(lcm_gen);
    c.args(args).args(lcm_files(dirs));
    let out = run(&mut c);
    // lcm-gen reports semantic errors on stdout and still exits 0: refuse any such report
    assert!(!out.contains("rror") && !out.contains("must"), "lcm-gen complained:\n{out}");
}

pub fn crosscheck_script() -> PathBuf {
    workspace().join("tests/python/lcm_crosscheck.py")
}

/// Runs `tests/python/lcm_crosscheck.py ARGS` and returns its stdout.
pub fn crosscheck(args: &[&str]) -> String {
    run(Command::new(python()).arg(crosscheck_script()).args(args))
}

/// Python types from lcm-gen 1.5.3 for the compiled types, in a temporary directory.
pub fn python_types() -> tempfile::TempDir {
    let dir = tempfile::tempdir().expect("temp dir");
    let p = dir.path().to_str().expect("UTF-8 temp path").to_string();
    lcm_gen(&lcm_gen_pypi(), &["-p", "--ppath", &p], &compiled_dirs());
    dir
}

/// Which generated registry holds a type (the cdsp types or the test fixtures).
pub fn encode_json(type_name: &str, v: &Value) -> Vec<u8> {
    let r = if lcmtypes::all_types().iter().any(|(n, _)| *n == type_name) {
        lcmtypes::encode_json(type_name, v)
    } else {
        lcmtypes::fixtures::encode_json(type_name, v)
    };
    r.unwrap_or_else(|e| panic!("encoding {type_name}: {e}"))
}

pub fn decode_any(bytes: &[u8]) -> Result<(&'static str, Value), lcmtypes::DecodeError> {
    match lcmtypes::decode_any(bytes) {
        Err(lcmtypes::DecodeError::UnknownFingerprint { .. }) => lcmtypes::fixtures::decode_any(bytes),
        other => other,
    }
}

/// Every compiled type: `(name, fingerprint)`.
pub fn compiled_types() -> Vec<(&'static str, u64)> {
    let mut v: Vec<(&'static str, u64)> = lcmtypes::all_types().to_vec();
    v.extend_from_slice(lcmtypes::fixtures::all_types());
    v
}

const STRINGS: &[&str] = &[
    "",
    "left",
    "héllo wörld",
    "日本語のテキスト",
    "🤖 robot ➜ goal",
    "tab\tnew line\n\"quoted\" \\ back",
    "Ωmega — ∑ µs",
];

/// Seeded sample values of any type of a set, as JSON in lcmtypes' convention: multi-element
/// arrays, negative and extreme numbers, unicode strings, nested and recursive types.
pub struct Sampler<'a> {
    set: &'a TypeSet,
    rng: ChaCha8Rng,
}

impl<'a> Sampler<'a> {
    pub fn new(set: &'a TypeSet, seed: u64) -> Self {
        Sampler { set, rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    pub fn value(&mut self, type_name: &str) -> Value {
        self.struct_value(type_name, 0)
    }

    fn struct_value(&mut self, type_name: &str, depth: usize) -> Value {
        let s = self.set.get(type_name).unwrap_or_else(|| panic!("unknown type {type_name}")).clone();
        let used_as_len: Vec<&str> = s
            .members
            .iter()
            .flat_map(|m| m.dims.iter())
            .filter_map(|d| match d {
                Dim::Variable { member } => Some(member.as_str()),
                Dim::Fixed { .. } => None,
            })
            .collect();
        let mut lens: BTreeMap<String, i64> = BTreeMap::new();
        let mut o = Map::new();
        for m in &s.members {
            let v = if used_as_len.contains(&m.name.as_str()) {
                let n = match depth {
                    0 => self.rng.gen_range(2..=4),
                    1 => self.rng.gen_range(1..=2),
                    _ => 0,
                };
                lens.insert(m.name.clone(), n);
                Value::from(n)
            } else {
                self.array(&m.ty, &m.dims, &lens, depth)
            };
            o.insert(m.name.clone(), v);
        }
        Value::Object(o)
    }

    fn array(&mut self, ty: &TypeRef, dims: &[Dim], lens: &BTreeMap<String, i64>, depth: usize) -> Value {
        match dims.first() {
            None => self.scalar(ty, depth),
            Some(d) => {
                let n = match d {
                    Dim::Fixed { size, .. } => *size as i64,
                    Dim::Variable { member } => lens[member],
                };
                Value::Array((0..n).map(|_| self.array(ty, &dims[1..], lens, depth)).collect())
            }
        }
    }

    fn int(&mut self, lo: i64, hi: i64) -> Value {
        let v = match self.rng.gen_range(0..6) {
            0 => lo,
            1 => hi,
            2 => -1,
            _ => self.rng.gen_range(lo..=hi),
        };
        Value::from(v)
    }

    fn scalar(&mut self, ty: &TypeRef, depth: usize) -> Value {
        match ty {
            TypeRef::Primitive(p) => match p {
                Primitive::Int8 => self.int(i8::MIN as i64, i8::MAX as i64),
                Primitive::Int16 => self.int(i16::MIN as i64, i16::MAX as i64),
                Primitive::Int32 => self.int(i32::MIN as i64, i32::MAX as i64),
                Primitive::Int64 => self.int(i64::MIN, i64::MAX),
                Primitive::Byte => Value::from(self.rng.gen::<u8>()),
                Primitive::Float => {
                    let v: f32 = match self.rng.gen_range(0..8) {
                        0 => f32::MAX,
                        1 => -f32::MIN_POSITIVE,
                        2 => 1.0e-40, // subnormal
                        _ => self.rng.gen_range(-100_000i32..100_000) as f32 / 64.0,
                    };
                    Value::from(v as f64)
                }
                Primitive::Double => {
                    let v: f64 = match self.rng.gen_range(0..10) {
                        0 => f64::MAX,
                        1 => -f64::MIN_POSITIVE,
                        2 => 5e-324,
                        3 => -0.0,
                        4 => std::f64::consts::PI,
                        _ => (self.rng.gen::<f64>() - 0.5) * 10f64.powi(self.rng.gen_range(-5..6)),
                    };
                    Value::from(v)
                }
                Primitive::String => {
                    let i = self.rng.gen_range(0..STRINGS.len());
                    Value::from(STRINGS[i])
                }
                Primitive::Boolean => Value::from(self.rng.gen::<bool>()),
            },
            TypeRef::User(q) => self.struct_value(&q.full(), depth + 1),
        }
    }
}

pub fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

pub fn unhex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

/// lcm-gen's Python (types generated into `ppath`) on each `(type, value, our bytes)`: returns,
/// per case, the bytes Python encodes `value` to and Python's decoding of our bytes.
pub fn python_round_trip(ppath: &Path, cases: &[(String, Value, Vec<u8>)]) -> Vec<(Vec<u8>, Value)> {
    let dir = tempfile::tempdir().expect("temp dir");
    let cases_path = dir.path().join("cases.json");
    let out_path = dir.path().join("out.json");
    let js: Vec<Value> =
        cases.iter().map(|(t, v, b)| serde_json::json!({"type": t, "value": v, "hex": hex(b)})).collect();
    std::fs::write(&cases_path, serde_json::to_string(&js).unwrap()).unwrap();
    crosscheck(&[
        "bytes",
        ppath.to_str().expect("UTF-8 path"),
        cases_path.to_str().unwrap(),
        out_path.to_str().unwrap(),
    ]);
    let out: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(out.len(), cases.len());
    out.into_iter().map(|o| (unhex(o["py_hex"].as_str().expect("py_hex")), o["decoded"].clone())).collect()
}
