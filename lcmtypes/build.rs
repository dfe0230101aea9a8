//! Generates the Rust message types from `lcm/*.lcm` with lcmgen (and, with the `test-fixtures`
//! feature, the fixtures of `../tests/fixtures/lcm` into `lcmtypes::fixtures`).

use std::path::{Path, PathBuf};

fn generate(dirs: &[&Path], root: &str, out: &Path) {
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
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let out_dir = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    println!("cargo:rerun-if-changed=build.rs");
    generate(&[&manifest.join("lcm")], "crate", &out_dir.join("lcmtypes_generated.rs"));
    if std::env::var_os("CARGO_FEATURE_TEST_FIXTURES").is_some() {
        let fixtures = manifest.join("../tests/fixtures/lcm");
        generate(&[&fixtures], "crate::fixtures", &out_dir.join("lcmtypes_fixtures.rs"));
    }
}
