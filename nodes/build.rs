//! Generates the LCM C bindings with bindgen from Debian's headers, found through pkg-config.

use std::env;
use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-changed=wrapper.h");
    let lib = pkg_config::Config::new().atleast_version("1.3").probe("lcm").unwrap_or_else(|e| {
        panic!(
            "LCM not found through pkg-config ({e}).\n\
                 Install it with: apt-get install liblcm-dev libglib2.0-dev pkg-config\n\
                 (tools/test does this for you)."
        )
    });
    let mut builder = bindgen::Builder::default()
        .header("wrapper.h")
        .allowlist_function("lcm_.*")
        .allowlist_type("lcm_.*")
        .allowlist_var("LCM_.*")
        .derive_default(false)
        .layout_tests(false)
        .parse_callbacks(Box::new(bindgen::CargoCallbacks::new()));
    for p in &lib.include_paths {
        builder = builder.clang_arg(format!("-I{}", p.display()));
    }
    let bindings = builder.generate().unwrap_or_else(|e| {
        panic!("bindgen failed on lcm/lcm.h ({e}); is libclang-dev installed? (apt-get install libclang-dev)")
    });
    let out = PathBuf::from(env::var("OUT_DIR").unwrap()).join("lcm_bindings.rs");
    bindings.write_to_file(&out).expect("write bindings");
}
