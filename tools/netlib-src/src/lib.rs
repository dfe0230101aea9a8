//! BLAS and LAPACK for clarabel's SDP cones: Debian's reference (Netlib) libraries, linked
//! statically by `build.rs`, in place of crates.io's `netlib-src` (the root `Cargo.toml` patches
//! it in). Nothing here is Rust code: depending on this crate links the archives.
//!
//! Why the reference libraries: their machine code is fixed at build time (Debian compiles them
//! for baseline x86-64, with no CPU dispatch and no threads), so an SDP solve gives the same bits
//! on every x86-64 CPU. OpenBLAS chooses its kernels by the CPU it loads on, and the learner's
//! models then depend on the machine (docs/replay.md, "Same bits on any x86-64 machine").
//!
//! Features: `static` and `system` are what this crate always does (static archives of the
//! system's packages) and change nothing; `cblas` is satisfied by Debian's `libblas.a`, which
//! contains CBLAS; `lapacke` and `tmg` are accepted so that dependents resolve, but LAPACKE and
//! TMG are not linked (nothing in the workspace calls them).
//!
//! ```
//! extern crate netlib_src;
//! extern "C" {
//!     fn ddot_(n: *const i32, x: *const f64, incx: *const i32, y: *const f64, incy: *const i32) -> f64;
//! }
//! let (x, y) = ([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]);
//! let d = unsafe { ddot_(&3, x.as_ptr(), &1, y.as_ptr(), &1) };
//! assert_eq!(d, 32.0);
//! ```

#![no_std]
