//! Small dense linear algebra for the 7-joint hot paths: the normal equations of damped least
//! squares, solved by an unrolled Cholesky factorisation on stack arrays (nalgebra's generic
//! decomposition costs several times more at this size).
//!
//! ```text
//! // (crate-internal) h = JᵀJ + λI, g = Jᵀe  →  Δq
//! let dq = solve_normal(&jac, &e, 6, 1e-3, &[false; 7]); // Option<[f64; 7]>: None if not PD
//! ```

use crate::arm::DOF;
use crate::model::Jacobian;

/// Solves `(JᵀWJ + λI) x = JᵀW e`, where W keeps the first `rows` rows (6 = full pose,
/// 3 = position only), with the `frozen` joints held at zero. `None` if the system is not
/// positive definite (λ too small for a rank-deficient J).
#[inline]
pub(crate) fn solve_normal(
    jac: &Jacobian,
    e: &[f64; 6],
    rows: usize,
    lambda: f64,
    frozen: &[bool; DOF],
) -> Option<[f64; DOF]> {
    let mut h = [[0.0f64; DOF]; DOF];
    let mut g = [0.0f64; DOF];
    for i in 0..DOF {
        if frozen[i] {
            continue;
        }
        for k in i..DOF {
            if frozen[k] {
                continue;
            }
            let mut s = 0.0;
            for r in 0..rows {
                s += jac[(r, i)] * jac[(r, k)];
            }
            h[k][i] = s;
        }
        h[i][i] += lambda;
        let mut s = 0.0;
        for r in 0..rows {
            s += jac[(r, i)] * e[r];
        }
        g[i] = s;
    }
    for i in 0..DOF {
        if frozen[i] {
            h[i][i] = 1.0;
        }
    }
    solve_spd_lower(&mut h, &mut g)?;
    Some(g)
}

/// In-place Cholesky solve of a symmetric positive definite system given by its lower triangle
/// (`h[row][col]`, row ≥ col). On success `g` holds the solution.
#[inline]
fn solve_spd_lower(h: &mut [[f64; DOF]; DOF], g: &mut [f64; DOF]) -> Option<()> {
    for j in 0..DOF {
        let mut d = h[j][j];
        for k in 0..j {
            d -= h[j][k] * h[j][k];
        }
        if d.is_nan() || d <= 0.0 {
            return None;
        }
        let d = d.sqrt();
        h[j][j] = d;
        let inv = 1.0 / d;
        for i in j + 1..DOF {
            let mut s = h[i][j];
            for k in 0..j {
                s -= h[i][k] * h[j][k];
            }
            h[i][j] = s * inv;
        }
    }
    // L y = g
    for i in 0..DOF {
        let mut s = g[i];
        for k in 0..i {
            s -= h[i][k] * g[k];
        }
        g[i] = s / h[i][i];
    }
    // Lᵀ x = y
    for i in (0..DOF).rev() {
        let mut s = g[i];
        for k in i + 1..DOF {
            s -= h[k][i] * g[k];
        }
        g[i] = s / h[i][i];
    }
    Some(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::SMatrix;

    #[test]
    fn matches_nalgebra_on_a_random_system() {
        let mut jac = Jacobian::zeros();
        for r in 0..6 {
            for c in 0..DOF {
                jac[(r, c)] = ((r * 7 + c) as f64 * 0.731).sin();
            }
        }
        let e = [0.1, -0.2, 0.3, 0.05, -0.02, 0.01];
        let frozen = [false, false, true, false, false, false, false];
        let x = solve_normal(&jac, &e, 6, 1e-2, &frozen).unwrap();
        let mut jf = jac;
        jf.column_mut(2).fill(0.0);
        let mut h: SMatrix<f64, DOF, DOF> = jf.transpose() * jf;
        for i in 0..DOF {
            h[(i, i)] += 1e-2;
        }
        let ev = nalgebra::SVector::<f64, 6>::from_row_slice(&e);
        let xn = h.cholesky().unwrap().solve(&(jf.transpose() * ev));
        for i in 0..DOF {
            assert!((x[i] - xn[i]).abs() < 1e-12, "{i}: {} vs {}", x[i], xn[i]);
        }
        assert_eq!(x[2], 0.0);
        // Position only: the last three rows do not count.
        let x3 = solve_normal(&jac, &e, 3, 1e-2, &[false; DOF]).unwrap();
        let mut j3 = jac;
        j3.fixed_rows_mut::<3>(3).fill(0.0);
        let mut h3: SMatrix<f64, DOF, DOF> = j3.transpose() * j3;
        for i in 0..DOF {
            h3[(i, i)] += 1e-2;
        }
        let xn3 = h3.cholesky().unwrap().solve(&(j3.transpose() * ev));
        for i in 0..DOF {
            assert!((x3[i] - xn3[i]).abs() < 1e-12);
        }
    }

    #[test]
    fn refuses_an_indefinite_system() {
        let jac = Jacobian::zeros();
        assert!(solve_normal(&jac, &[0.0; 6], 6, 0.0, &[false; DOF]).is_none());
    }
}
