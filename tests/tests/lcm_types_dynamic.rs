//! The run-time decoder (`lcm_typedb::TypeDb` over `.lcm` files parsed at run time) against
//! upstream lcm-gen: randomly generated `.lcm` types (a seeded generator of definitions: every
//! primitive, nested and recursive structs, several packages, fixed, variable and
//! multi-dimensional arrays, constants, several names per declaration, comments) get Python code
//! from lcm-gen 1.5.3, which encodes seeded random values; the dynamic decoder must give those
//! values back, by fingerprint. Truncated and mutated bytes give errors, never panics. And for
//! the compiled types, dynamic and generated decoders agree value for value and error for error.

#[path = "lcm_types_support/counting_alloc.rs"]
mod counting_alloc;
#[path = "lcm_types_support/mod.rs"]
mod support;

use std::fmt::Write as _;
use std::path::Path;

use counting_alloc::{justified, measured};
use lcm_typedb::{Origin, TypeDb};
use lcmgen::{Primitive, TypeSet};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{json, Value};
use support::*;

const SEEDS: u64 = 12;
const TYPES_PER_SEED: usize = 7;
const VALUES_PER_TYPE: u64 = 3;

const WORDS: &[&str] =
    &["speed", "pose", "count", "gain", "label", "flag", "data", "offset", "scale", "mode", "level", "temp"];

/// One declaration: a type and the names (with their dimensions) it declares.
struct Decl {
    ty: String,
    names: Vec<String>,
}

/// Seeded random `.lcm` definitions: `(file name, text)` per struct, over three packages of one
/// seed (`r{seed}`, `r{seed}.geo`, `q{seed}`).
fn random_files(seed: u64) -> Vec<(String, String)> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let packages = [format!("r{seed}"), format!("r{seed}.geo"), format!("q{seed}")];
    let mut made: Vec<(String, String)> = Vec::new(); // (package, struct name)
    let mut files = Vec::new();
    for i in 0..TYPES_PER_SEED {
        let pkg = packages[rng.gen_range(0..packages.len())].clone();
        let name = format!("s{i}_t");
        let mut decls: Vec<Decl> = Vec::new();
        let mut lengths: Vec<String> = Vec::new();
        let members = if rng.gen_bool(0.05) { 0 } else { rng.gen_range(1..=7) };
        let mut recursive = false;
        for k in 0..members {
            let ty = if !made.is_empty() && rng.gen_bool(0.3) {
                let (p, n) = &made[rng.gen_range(0..made.len())];
                // the same package may be left out, another one may not
                if *p == pkg && rng.gen_bool(0.5) {
                    n.clone()
                } else {
                    format!("{p}.{n}")
                }
            } else if !recursive && rng.gen_bool(0.08) {
                recursive = true;
                format!("SELF:{name}")
            } else {
                Primitive::ALL[rng.gen_range(0..Primitive::ALL.len())].lcm_name().to_string()
            };
            let self_ref = ty.starts_with("SELF:");
            let ty = ty.trim_start_matches("SELF:").to_string();
            let ndims = if self_ref { 1 } else { [0, 0, 0, 0, 1, 1, 1, 2, 2, 3][rng.gen_range(0..10)] };
            let mut dims = String::new();
            let mut added_length = false;
            for d in 0..ndims {
                // a member containing its own type must do so through a variable dimension
                if !self_ref && rng.gen_bool(0.5) {
                    let _ = write!(dims, "[{}]", rng.gen_range(1..=3));
                    continue;
                }
                let len = if !lengths.is_empty() && rng.gen_bool(0.5) {
                    lengths[rng.gen_range(0..lengths.len())].clone()
                } else {
                    let l = format!("n{k}_{d}");
                    let lt = ["int8_t", "int16_t", "int32_t", "int64_t"][rng.gen_range(0..4)];
                    decls.push(Decl { ty: lt.into(), names: vec![l.clone()] });
                    lengths.push(l.clone());
                    added_length = true;
                    l
                };
                let _ = write!(dims, "[{len}]");
            }
            let member = format!("{}_{k}{dims}", WORDS[rng.gen_range(0..WORDS.len())]);
            match decls.last_mut() {
                Some(last) if last.ty == ty && !added_length && rng.gen_bool(0.4) => last.names.push(member),
                _ => decls.push(Decl { ty, names: vec![member] }),
            }
        }
        let mut text = format!("// random type {i} of seed {seed}\npackage {pkg};\n\n/* {name}:\n   generated */\nstruct {name}\n{{\n");
        for d in &decls {
            let _ = writeln!(
                text,
                "    {} {};{}",
                d.ty,
                d.names.join(", "),
                if rng.gen_bool(0.3) { " // note" } else { "" }
            );
        }
        for c in 0..rng.gen_range(0..3) {
            let (ty, value) = match rng.gen_range(0..4) {
                0 => ("int8_t", "-0x10".to_string()),
                1 => ("int32_t", rng.gen_range(-1000..1000).to_string()),
                2 => ("int64_t", "0x7fffffffffffffff".to_string()),
                _ => ("double", format!("{}e-3", rng.gen_range(-99..99))),
            };
            let _ = writeln!(text, "    const {ty} K{c} = {value};");
        }
        text.push_str("}\n");
        files.push((format!("{}/{name}.lcm", pkg.replace('.', "/")), text));
        made.push((pkg, name));
    }
    files
}

fn write_files(dir: &Path, files: &[(String, String)]) {
    for (f, text) in files {
        let p = dir.join(f);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, text).unwrap();
    }
}

/// lcm-gen's Python encoding of each `(type, value)`.
fn python_encode(ppath: &Path, cases: &[(String, Value)]) -> Vec<Vec<u8>> {
    let dir = tempfile::tempdir().unwrap();
    let (cases_path, out_path) = (dir.path().join("cases.json"), dir.path().join("out.json"));
    let js: Vec<Value> = cases.iter().map(|(t, v)| json!({"type": t, "value": v})).collect();
    std::fs::write(&cases_path, serde_json::to_string(&js).unwrap()).unwrap();
    crosscheck(&[
        "encode",
        ppath.to_str().unwrap(),
        cases_path.to_str().unwrap(),
        out_path.to_str().unwrap(),
    ]);
    let out: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(&out_path).unwrap()).unwrap();
    assert_eq!(out.len(), cases.len());
    out.iter().map(|o| unhex(o["py_hex"].as_str().unwrap())).collect()
}

#[test]
fn random_types_encoded_by_lcm_gen_python_decode_to_the_same_values() {
    let types_dir = tempfile::tempdir().unwrap();
    for seed in 0..SEEDS {
        write_files(types_dir.path(), &random_files(seed));
    }
    let set: TypeSet = type_set(&[types_dir.path().to_path_buf()]);
    let db = TypeDb::load_dir(types_dir.path()).unwrap_or_else(|e| panic!("{e}"));

    let ppath = tempfile::tempdir().unwrap();
    lcm_gen(
        &lcm_gen_pypi(),
        &["-p", "--ppath", ppath.path().to_str().unwrap()],
        &[types_dir.path().to_path_buf()],
    );

    let mut cases = Vec::new();
    for s in set.structs() {
        for k in 0..VALUES_PER_TYPE {
            let name = s.name.full();
            let v = Sampler::new(&set, k * 7919 + name.len() as u64).value(&name);
            cases.push((name, v));
        }
    }
    let encoded = python_encode(ppath.path(), &cases);

    let (mut bytes_total, mut dims_seen, mut nested_seen) = (0usize, [0usize; 4], 0usize);
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for ((name, value), bytes) in cases.iter().zip(&encoded) {
        let d = db.decode(bytes).unwrap_or_else(|e| panic!("{name}: lcm-gen's bytes refused: {e}\n{value}"));
        assert_eq!(
            d.fingerprint,
            set.fingerprint(name).unwrap(),
            "{name}: fingerprint differs from lcm-gen's"
        );
        // types with the same members (empty ones, say) share a fingerprint: the first by name
        let first = set.structs().find(|s| set.fingerprint(&s.name.full()) == Some(d.fingerprint)).unwrap();
        assert_eq!(d.type_name, first.name.full());
        assert_eq!(d.origin, Origin::Dir);
        assert_eq!(&d.value, value, "{name}: decoded value differs");
        bytes_total += bytes.len();
        // truncated anywhere: an error naming the type, never a panic
        for _ in 0..4 {
            let cut = rng.gen_range(0..bytes.len());
            let e = db.decode(&bytes[..cut]).expect_err("a truncated message decoded").to_string();
            assert!(cut < 8 || e.contains(name.as_str()), "{name} cut at {cut}: {e}");
        }
        // mutated: an error or a value, never a panic
        for _ in 0..8 {
            let mut m = bytes.clone();
            let i = rng.gen_range(8.min(m.len() - 1)..m.len());
            m[i] = rng.gen();
            let _ = db.decode(&m);
        }
        let s = set.get(name).unwrap();
        for m in &s.members {
            dims_seen[m.dims.len().min(3)] += 1;
            nested_seen += matches!(m.ty, lcmgen::TypeRef::User(_)) as usize;
        }
    }
    // the generator must have reached every kind it promises
    assert!(dims_seen.iter().all(|n| *n > 0), "dimensions 0..=3 seen {dims_seen:?}");
    assert!(nested_seen > 0);
    let recursive =
        set.structs().filter(|s| s.members.iter().any(|m| m.ty == lcmgen::TypeRef::User(s.name.clone())));
    assert!(recursive.count() > 0, "no recursive type");
    let text: String = (0..SEEDS).flat_map(random_files).map(|(_, t)| t).collect();
    for p in Primitive::ALL {
        assert!(text.contains(&format!("    {} ", p.lcm_name())), "no member of type {}", p.lcm_name());
    }
    assert!(text.contains(", ") && text.contains("const ") && text.contains("[n"), "declaration forms");
    eprintln!(
        "{} random types over {} seeds, {} values encoded by lcm-gen's Python ({bytes_total} bytes), decoded; dims {dims_seen:?}, {nested_seen} nested members",
        set.structs().count(),
        SEEDS,
        cases.len()
    );
}

#[test]
fn the_dynamic_decoder_agrees_with_the_generated_code_on_every_compiled_type() {
    let dirs = compiled_dirs();
    let refs: Vec<&Path> = dirs.iter().map(|d| d.as_path()).collect();
    let mut db = TypeDb::empty();
    db.add_dirs(&refs).unwrap();
    let set = type_set(&dirs);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (name, fp) in compiled_types() {
        assert_eq!(db.fingerprint_of(name), Some(fp));
        for seed in 0..4 {
            let v = Sampler::new(&set, seed).value(name);
            let bytes = encode_json(name, &v);
            let d = db.decode(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!((d.type_name.as_str(), &d.value), (name, &v));
            for _ in 0..20 {
                let mut m = bytes.clone();
                match rng.gen_range(0..3) {
                    0 => m.truncate(rng.gen_range(0..m.len())),
                    1 => {
                        let i = rng.gen_range(0..m.len());
                        m[i] = rng.gen();
                    }
                    // a length-like field: a huge int32 somewhere after the fingerprint
                    _ if m.len() >= 12 => {
                        let i = rng.gen_range(8..=m.len() - 4);
                        m[i..i + 4].copy_from_slice(&i32::MAX.to_be_bytes());
                    }
                    _ => {}
                }
                let (ours, largest) = measured(|| db.decode(&m).map(|d| d.value).map_err(|e| e.to_string()));
                assert!(largest <= justified(m.len()), "{name}: allocated {largest} for {} bytes", m.len());
                let theirs = decode_any(&m).map(|(_, v)| v).map_err(|e| e.to_string());
                match (&ours, &theirs) {
                    // the unknown-fingerprint wording differs (which database); the rest may not
                    (Err(a), Err(b)) if a.starts_with("fingerprint") && b.starts_with("fingerprint") => {}
                    _ => assert_eq!(ours, theirs, "{name}: dynamic and generated decoders disagree"),
                }
            }
        }
    }
}
