//! The C math library's transcendental functions (`sin`, `cos`, `exp`, `log`, `pow`, `atan2`, …)
//! for the whole program, computed by the [`libm`] crate (a Rust port of musl's libm) and, for
//! `exp`, by [`exp::exp`], instead of glibc's, so that they give the same bits on every x86-64 CPU.
//!
//! Why: glibc chooses among variants of `exp`, `log`, `pow`, `sin`, `cos`, `tan`, `atan`,
//! `atan2`, `asin`, `acos` (and their `f32` forms) by the CPU at load time (ifuncs: FMA/AVX2 or
//! SSE2 code). The variants agree to within an ulp, not to the bit: over a million random
//! arguments about 0.07% of `exp`, `sin`, `cos` and `pow` results differ in the last bit between
//! a CPU with FMA and one without (or the same CPU under
//! `GLIBC_TUNABLES=glibc.cpu.hwcaps=-AVX2,-FMA`). A learner that evaluates millions of gating
//! exponentials then trains a different model on another machine.
//!
//! How: every function here is defined with its C name and C ABI (`#[no_mangle]`), so the static
//! linker binds every call in the executable to it, whoever makes the call: `f64::sin` and
//! `f64::exp` in our crates (LLVM lowers them to calls of `sin`, `exp`, and merges a `sin`/`cos`
//! pair into `sincos`), nalgebra's and `k`'s quaternion and rotation code, and the reference
//! LAPACK's Fortran `LOG`/`**`. A regular definition in the link wins over the shared
//! `libm.so.6`'s, so these symbols are not imported from glibc at all; `tools/cli/tests/same_bits.rs`
//! checks that on `cdsp` and every node binary. The functions that are exact in every implementation
//! (`sqrt`, `fma`, `floor`, `fabs`, …) are left to glibc and the compiler.
//!
//! A crate links this one with `use portable_math as _;` (learner and robot do). Its own calls of
//! `exp`, `sin`, … are undefined symbols in its object files, so the linker takes this crate's
//! object file, one codegen unit (see the root `Cargo.toml`), and with it every definition here.
//! [`linked`] tells at run time whether that happened.
//!
//! ```
//! // The same function, by its Rust name and through the C symbol the program calls.
//! let x = 0.7_f64;
//! assert_eq!(portable_math::sin(x).to_bits(), libm::sin(x).to_bits());
//! extern "C" {
//!     #[link_name = "exp"]
//!     fn c_exp(x: f64) -> f64;
//! }
//! assert_eq!(unsafe { c_exp(x) }.to_bits(), portable_math::exp::exp(x).to_bits());
//! assert!(portable_math::linked());
//! ```

#![no_std]

/// Defines `#[no_mangle] extern "C"` functions with the C math library's names that forward to
/// the `libm` crate's functions of the same names.
macro_rules! c_math {
    ($t:ty: $($name:ident($($arg:ident),+)),+ $(,)?) => {
        $(
            #[doc = concat!("`", stringify!($name), "` of the C math library, computed by `libm::",
                stringify!($name), "` (the same bits on every CPU).")]
            #[no_mangle]
            pub extern "C" fn $name($($arg: $t),+) -> $t {
                libm::$name($($arg),+)
            }
        )+
    };
}

pub mod exp;

/// `exp` of the C math library, computed by [`exp::exp`] (the same bits on every CPU, and as fast
/// as glibc's table-driven `exp`; the `libm` crate's is a fifth of LASA's training time).
#[no_mangle]
pub extern "C" fn exp(x: f64) -> f64 {
    exp::exp(x)
}

c_math!(f64:
    acos(x), asin(x), atan(x), atan2(y, x), cos(x), sin(x), tan(x),
    exp2(x), exp10(x), expm1(x), log(x), log2(x), log10(x), log1p(x), pow(x, y),
    sinh(x), cosh(x), tanh(x), asinh(x), acosh(x), atanh(x), cbrt(x), hypot(x, y),
);

c_math!(f32:
    acosf(x), asinf(x), atanf(x), atan2f(y, x), cosf(x), sinf(x), tanf(x),
    expf(x), exp2f(x), exp10f(x), expm1f(x), logf(x), log2f(x), log10f(x), log1pf(x), powf(x, y),
    sinhf(x), coshf(x), tanhf(x), asinhf(x), acoshf(x), atanhf(x), cbrtf(x), hypotf(x, y),
);

/// `sincos` of the C math library (LLVM emits it for a `sin` and a `cos` of one argument).
///
/// # Safety
/// `s` and `c` must be valid for writes of one `f64` each, as C's `sincos` requires.
#[no_mangle]
pub unsafe extern "C" fn sincos(x: f64, s: *mut f64, c: *mut f64) {
    let (sv, cv) = libm::sincos(x);
    // SAFETY: the caller passes two writable f64 locations (C's contract for sincos).
    unsafe {
        s.write(sv);
        c.write(cv);
    }
}

/// `sincosf` of the C math library.
///
/// # Safety
/// `s` and `c` must be valid for writes of one `f32` each, as C's `sincosf` requires.
#[no_mangle]
pub unsafe extern "C" fn sincosf(x: f32, s: *mut f32, c: *mut f32) {
    let (sv, cv) = libm::sincosf(x);
    // SAFETY: as for `sincos`.
    unsafe {
        s.write(sv);
        c.write(cv);
    }
}

/// The C names this crate defines, for checks that a binary imports none of them from glibc.
pub const ROUTED: &[&str] = &[
    "acos", "asin", "atan", "atan2", "cos", "sin", "tan", "exp", "exp2", "exp10", "expm1", "log", "log2",
    "log10", "log1p", "pow", "sinh", "cosh", "tanh", "asinh", "acosh", "atanh", "cbrt", "hypot", "sincos",
    "acosf", "asinf", "atanf", "atan2f", "cosf", "sinf", "tanf", "expf", "exp2f", "exp10f", "expm1f", "logf",
    "log2f", "log10f", "log1pf", "powf", "sinhf", "coshf", "tanhf", "asinhf", "acoshf", "atanhf", "cbrtf",
    "hypotf", "sincosf",
];

/// True when the program's `exp` is this crate's. Calling it from a crate also keeps this crate's
/// object file in that crate's links (see the module docs).
#[inline(never)]
pub fn linked() -> bool {
    extern "C" {
        #[link_name = "exp"]
        fn program_exp(x: f64) -> f64;
    }
    // The symbol the program binds `exp` to is either this crate's function or glibc's.
    let ours: extern "C" fn(f64) -> f64 = exp;
    // SAFETY: `exp` has the C signature declared above.
    let theirs: unsafe extern "C" fn(f64) -> f64 = program_exp;
    ours as usize == theirs as usize
}

#[cfg(test)]
mod tests {
    extern crate std;
    use std::vec::Vec;

    #[test]
    fn std_float_methods_call_these_functions() {
        // f64::exp / sin / powf lower to the C symbols, which this crate defines in this binary.
        let xs: Vec<f64> = (0..2000).map(|i| (i as f64 - 1000.0) * 0.0137).collect();
        for &x in &xs {
            assert_eq!(std::hint::black_box(x).exp().to_bits(), super::exp::exp(x).to_bits(), "exp({x})");
            assert_eq!(std::hint::black_box(x).sin().to_bits(), libm::sin(x).to_bits(), "sin({x})");
            assert_eq!(std::hint::black_box(x).cos().to_bits(), libm::cos(x).to_bits(), "cos({x})");
            let y = x.abs() + 0.5;
            assert_eq!(std::hint::black_box(y).ln().to_bits(), libm::log(y).to_bits(), "ln({y})");
            assert_eq!(y.powf(std::hint::black_box(0.37)).to_bits(), libm::pow(y, 0.37).to_bits());
            assert_eq!(x.atan2(std::hint::black_box(0.3)).to_bits(), libm::atan2(x, 0.3).to_bits());
            let (s, c) = std::hint::black_box(x).sin_cos();
            assert_eq!((s.to_bits(), c.to_bits()), (libm::sin(x).to_bits(), libm::cos(x).to_bits()));
        }
        assert!(super::linked());
    }
}
