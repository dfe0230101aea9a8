//! Generates the Rust message types from `lcm/*.lcm` with lcmgen (and, with the `test-fixtures`
//! feature, the fixtures of `../tests/fixtures/lcm` into `lcmtypes::fixtures`), and embeds the
//! `.lcm` sources themselves (`lcmtypes::catalog::LCM_SOURCES`) so that the binary can describe
//! its own types in the logs it writes.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn generate(dirs: &[&Path], root: &str, out: &Path) -> lcmgen::TypeSet {
    for d in dirs {
        println!("cargo:rerun-if-changed={}", d.display());
    }
    let set = lcmgen::TypeSet::load_dirs(dirs).unwrap_or_else(|e| panic!("lcmtypes: {e}"));
    for f in set.files() {
        println!("cargo:rerun-if-changed={f}");
    }
    let opt = lcmgen::rust::Options { root: root.to_string(), runtime: "crate".to_string(), registry: true };
    let code = lcmgen::rust::emit(&set, &opt).unwrap_or_else(|e| panic!("lcmtypes: {e}"));
    std::fs::write(out, code).unwrap_or_else(|e| panic!("lcmtypes: cannot write {}: {e}", out.display()));
    set
}

/// `LCM_SOURCES`: `(file name relative to lcm/, text)` of every file of `set`, sorted.
fn embed_sources(lcm_dir: &Path, set: &lcmgen::TypeSet, out: &Path) {
    let mut code = String::from("/// `(file name under lcmtypes/lcm, text)` of every `.lcm` file this crate's types are\n/// generated from, sorted by name.\npub const LCM_SOURCES: &[(&str, &str)] = &[\n");
    for f in set.files() {
        let rel = Path::new(f).strip_prefix(lcm_dir).unwrap_or_else(|_| Path::new(f));
        let _ = writeln!(code, "    ({:?}, include_str!({f:?})),", rel.display().to_string());
    }
    code.push_str("];\n");
    std::fs::write(out, code).unwrap_or_else(|e| panic!("lcmtypes: cannot write {}: {e}", out.display()));
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    println!("cargo:rerun-if-changed=build.rs");
    let lcm_dir = manifest.join("lcm");
    let set = generate(&[&lcm_dir], "crate", &out_dir.join("lcmtypes_generated.rs"));
    embed_sources(&lcm_dir, &set, &out_dir.join("lcm_sources.rs"));
    if std::env::var_os("CARGO_FEATURE_TEST_FIXTURES").is_some() {
        let fixtures = manifest.join("../tests/fixtures/lcm");
        generate(&[&fixtures], "crate::fixtures", &out_dir.join("lcmtypes_fixtures.rs"));
    }
}
