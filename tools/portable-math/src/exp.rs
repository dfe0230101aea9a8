//! `exp` by table and polynomial (Tang's method), in plain IEEE double operations: the same bits on
//! every CPU, and nearly as fast as glibc's table-driven `exp` (the learned field's evaluation is
//! 10% slower with it, 38% with the `libm` crate's, FreeBSD's rational approximation with a
//! division; `exp` is a fifth of the LASA benchmark's profile).
//!
//! exp(x) = 2^e · 2^(j/128) · exp(r), with k = e·128 + j the integer nearest to x·128/ln 2 and
//! r = x − k·ln 2/128, |r| ≤ ln 2/256 + ε. 2^(j/128) comes from a table of double-double values
//! (build.rs), exp(r) − 1 from its Taylor polynomial of degree 5 (the first term left out is below
//! 2^-60 relative at this |r|); the one rounding that matters is the last addition, so the error
//! is about half an ulp (the tests check it against `libm::exp` and correctly rounded reference
//! values). Arguments outside the plain range
//! (|x| ≥ 708, tiny or not finite) go to `libm::exp`, which handles overflow, underflow to
//! subnormals and the special values.
//!
//! ```
//! let x = 1.0_f64;
//! assert_eq!(portable_math::exp::exp(x), std::f64::consts::E);
//! ```

include!(concat!(env!("OUT_DIR"), "/exp_table.rs"));

/// 128 / ln 2, the double nearest to it.
const INV_LN2_N: f64 = f64::from_bits(0x4067_1547_652b_82fe);
/// ln 2 / 128 in two parts: the high part has 32 significant bits, so `k · LN2_HI_N` is exact for
/// every |k| < 2^21 (here |k| ≤ 708 · 128 / ln 2 < 2^17).
const LN2_HI_N: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000) / 128.0;
const LN2_LO_N: f64 = f64::from_bits(0x3dea_39ef_3579_3c76) / 128.0;
/// 1.5 · 2^52: adding and subtracting it rounds to the nearest integer (ties to even).
const SHIFT: f64 = 6_755_399_441_055_744.0;

/// e^x, about half an ulp from the exact value, the same bits on every CPU.
#[inline]
pub fn exp(x: f64) -> f64 {
    let ax = libm::fabs(x);
    // Below 2^-54, 1 + x is the answer; libm says so, as it handles overflow and underflow.
    if ax.is_nan() || ax >= 708.0 || ax < f64::from_bits(0x3c90_0000_0000_0000) {
        return libm::exp(x);
    }
    let kd = (x * INV_LN2_N + SHIFT) - SHIFT;
    let k = kd as i64;
    let r = (x - kd * LN2_HI_N) - kd * LN2_LO_N;
    // exp(r) − 1 = r + r²/2 + r³/6 + r⁴/24 + r⁵/120.
    let r2 = r * r;
    let p = r + r2 * (0.5 + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0))));
    let (hi, lo) = EXP_TABLE[(k & 127) as usize];
    // 2^(j/128) · (1 + p), rounded once at the end.
    let m = hi + (hi * p + lo * (1.0 + p));
    // 2^e with e = floor(k / 128) in [-1022, 1021]: a normal power of two, so the product is exact.
    let e = k >> 7;
    m * f64::from_bits(((e + 1023) as u64) << 52)
}

#[cfg(test)]
mod tests {
    use super::exp;

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    /// The libm crate's `exp` is faithful (under one ulp) but rounds about one argument in ten
    /// the other way; this one must stay within one ulp of it everywhere.
    #[test]
    fn within_one_ulp_of_libm_everywhere() {
        let mut s = 0x9e37_79b9_7f4a_7c15_u64;
        for i in 0..2_000_000 {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            let u = (s >> 11) as f64 / (1u64 << 53) as f64;
            // half the samples over the whole range, half near zero where most calls are
            let x = if i % 2 == 0 { (u - 0.5) * 1416.0 } else { (u - 0.5) * 8.0 };
            assert!(ulps(exp(x), libm::exp(x)) <= 1, "exp({x}) = {} vs libm {}", exp(x), libm::exp(x));
        }
    }

    /// 64 pseudo-random arguments (a third in ±700, the rest in ±3) and e^x rounded to the nearest
    /// double, computed with 50-digit decimal arithmetic (Python's `decimal`) when this was
    /// written. The method rounds about 99.9% of arguments correctly, and all of these.
    #[test]
    fn correctly_rounded_on_reference_values() {
        const CORRECTLY_ROUNDED: [(u64, u64); 64] = [
            (0xc06ed44ac963f43b, 0x29b22742b8716f69),
            (0xc000c25d87a18d16, 0x3fbf824c505d3148),
            (0x3fecfabb3128abfa, 0x4003c996f29b8e69),
            (0xc082b4b6adca374c, 0x09f561d137b2cc84),
            (0x3fcb8eb069095700, 0x3ff3d7f524c45da8),
            (0xbfe9c9a88a0359ba, 0x3fdc96be813b2cd4),
            (0xc08356697b9e6a11, 0x0823228b01887fe0),
            (0x3fa6d7b2d271b0a0, 0x3ff0bae0d9326c68),
            (0xc0063340db7bfc2c, 0x3fafec0ec755e990),
            (0xc0573958c43478cf, 0x378f8b85621e4859),
            (0xc004a59dd68e5776, 0x3fb3619e87e8144d),
            (0xc003a55188b19768, 0x3fb5f711cb114b4e),
            (0xc05a6b14a5a9f665, 0x36675bd7cea60867),
            (0x3fff60b7c2c912e1, 0x401c6dce05a4bd8a),
            (0xc0020eb8b450b79e, 0x3fbac9f823c2be45),
            (0xc07837727b3a3f5a, 0x1d000fb1d5826348),
            (0x3fe8779905fdeed2, 0x40012f60a05efa79),
            (0x40057d728e5f0524, 0x402d5a69e73a2369),
            (0x405afc6c981e1056, 0x49aa8bf1aaca3309),
            (0xbfe3d65c7ecf52c4, 0x3fe13734b8d6f274),
            (0x4006dc39055394e9, 0x40316b20465089c3),
            (0xc083d646235cab4e, 0x06b260ca3f8c0689),
            (0x400134dc44cc8e77, 0x40212f0337efef26),
            (0xbff4328feaf867a5, 0x3fd21c816b4a028a),
            (0xc07f20afa666145d, 0x1306410f97519eed),
            (0xc0025891a893139a, 0x3fb9d7166c3b9f0c),
            (0xbff262c02d46e3c1, 0x3fd44866a218fcd0),
            (0x407ba93afe659b88, 0x67d6aeb3409f08ae),
            (0xbffea677eec369b3, 0x3fc2d8fff7d50977),
            (0x3fdf559f5b6af59c, 0x3ffa1b4cc95ef904),
            (0x40684f52cadc13e6, 0x5177d02577fad9c5),
            (0xbfe87fea7da962f6, 0x3fddc35882765db7),
            (0x3fd25578d22e6ac0, 0x3ff54eb34885084b),
            (0xc08320c37371e267, 0x08be8bfdd1ce8fe8),
            (0xc005239eee493387, 0x3fb2398de0f4cb57),
            (0xbffc3a5bd20b03c4, 0x3fc5edab8970436f),
            (0x406f91eb3661a221, 0x56b4a28033348eec),
            (0xbfdbcdf74ab169b0, 0x3fe4b9546166590c),
            (0xbff1d784e669abcc, 0x3fd4fbef7ca833d8),
            (0x405df257cce68b20, 0x4abc28d0ef24c8a3),
            (0xbfd1fa29bea4e044, 0x3fe829d971684164),
            (0xbff338ed2104d565, 0x3fd33fdf3457a423),
            (0x4079c219b2e758cd, 0x6517e9d26f632626),
            (0x3ff31a7cb95ba2f8, 0x400a66b2c28df1b8),
            (0xbff891158b048a9c, 0x3fcb9114b4f03be8),
            (0x405a0c5d4be2ca43, 0x4953f5a2cfeb52c8),
            (0x3fc359d58f87fac0, 0x3ff29c7cb84ef2f8),
            (0x400201b0860f9422, 0x4022fdbada38df5e),
            (0x407413931158bc57, 0x5ce5846298f988d4),
            (0xbff45ba438b14727, 0x3fd1ee3ce29f978c),
            (0x40070c6376706fc0, 0x4031d53da1a9e43c),
            (0xc080b5a9ccf34b47, 0x0fb7e8fd6c2725e7),
            (0xbfdf70daa814f21c, 0x3fe3944cf0161d5a),
            (0x3ff8af7ed81acba0, 0x4012b626dd035b7a),
            (0xc07e738be26ad7eb, 0x140100d5bf755030),
            (0xbfb0f3e2af08aed0, 0x3fedf3161d160b98),
            (0xc0061e38a23a56b6, 0x3fb02034f889e000),
            (0x406d701203f2acb7, 0x552b0e3b2f8d9b74),
            (0x3ff96617f6b2689f, 0x40139086bcd52930),
            (0x3fdc0abdf5e0639c, 0x3ff8cc2b6f12cbee),
            (0x40806d59fb69b1d6, 0x6f54d22d8101e290),
            (0xbff1e15753eb24e5, 0x3fd4ef11bf0caa42),
            (0x3ff2bf943433bf7b, 0x4009d2586b566543),
            (0x406083c53f1d60fb, 0x4bd8591ac296cf36),
        ];
        for (x, want) in CORRECTLY_ROUNDED {
            let (x, want) = (f64::from_bits(x), f64::from_bits(want));
            assert_eq!(exp(x), want, "exp({x})");
        }
    }

    #[test]
    fn exact_and_special_values() {
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-0.0), 1.0);
        assert_eq!(exp(1.0), core::f64::consts::E);
        assert_eq!(exp(core::f64::consts::LN_2), 2.0);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(f64::INFINITY), f64::INFINITY);
        assert!(exp(f64::NAN).is_nan());
        assert_eq!(exp(710.0), f64::INFINITY);
        assert_eq!(exp(-746.0), 0.0);
        // around the switch to libm at |x| = 708
        for x in [707.999_999_999_999_9, -707.999_999_999_999_9, 708.0, -708.0] {
            assert!(ulps(exp(x), libm::exp(x)) <= 1, "exp({x})");
        }
    }

    #[test]
    fn table_is_two_to_the_j_over_128() {
        for (j, &(hi, lo)) in super::EXP_TABLE.iter().enumerate() {
            // hi is the nearest double (|lo| at most half an ulp of hi), and hi^128 ≈ 2^j
            assert!(libm::fabs(lo) <= hi * f64::EPSILON / 2.0, "j = {j}: lo {lo:e} too large for hi {hi}");
            let v = libm::exp2(j as f64 / 128.0);
            assert!(ulps(hi, v) <= 1, "j = {j}: {hi} vs exp2 {v}");
        }
    }
}
