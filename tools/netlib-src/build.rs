//! Links Debian's reference BLAS and LAPACK (packages `libblas-dev`, `liblapack-dev`) statically,
//! by the archives' full directory, so that the SDP solver's dense linear algebra is the same
//! machine code on every x86-64 CPU: the reference libraries are compiled once for baseline
//! x86-64 and choose nothing at run time, unlike OpenBLAS's DYNAMIC_ARCH kernels.
//!
//! `-lblas` alone is not enough: Debian's alternatives system points
//! `/usr/lib/<multiarch>/libblas.a` (and `liblapack.a`, `libblas.so`) at OpenBLAS whenever
//! `libopenblas-dev` is installed, so the search path is set to the reference libraries' own
//! directories (`…/blas`, `…/lapack`), which nothing redirects.

use std::env;
use std::path::PathBuf;

fn main() {
    let arch = env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let os = env::var("CARGO_CFG_TARGET_OS").unwrap_or_default();
    let target_env = env::var("CARGO_CFG_TARGET_ENV").unwrap_or_default();
    let multiarch = format!("{arch}-{os}-{target_env}");
    let root = PathBuf::from("/usr/lib").join(&multiarch);
    for (dir, lib, package) in [("lapack", "lapack", "liblapack-dev"), ("blas", "blas", "libblas-dev")] {
        let dir = root.join(dir);
        let archive = dir.join(format!("lib{lib}.a"));
        println!("cargo:rerun-if-changed={}", archive.display());
        if !archive.is_file() {
            panic!(
                "reference {} not found: {} is missing; install Debian's `{package}` \
                 (tools/setup.sh does), target {multiarch}",
                lib.to_uppercase(),
                archive.display()
            );
        }
        println!("cargo:rustc-link-search=native={}", dir.display());
        println!("cargo:rustc-link-lib=static={lib}");
    }
    // The reference libraries are Fortran (gfortran 12's runtime: I/O for XERBLA, string helpers).
    println!("cargo:rustc-link-lib=dylib=gfortran");
}
