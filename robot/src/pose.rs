//! Gripper poses: position in metres and a unit quaternion (scalar first, w, x, y, z), with
//! validated construction from untrusted numbers and the rotation helpers the IK needs.
//!
//! ```
//! use robot::Pose;
//! // A slightly non-unit quaternion (printed with few digits) is normalised ...
//! let p = Pose::from_slices(&[0.7, 0.2, 0.3], &[0.7071, 0.0, 0.7071, 0.0]).unwrap();
//! assert!((p.orientation.norm() - 1.0).abs() < 1e-12);
//! // ... one far from unit norm is refused.
//! assert!(Pose::from_slices(&[0.7, 0.2, 0.3], &[2.0, 0.0, 0.0, 0.0]).is_err());
//! ```

use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::error::{check_finite, RobotError};

/// A quaternion whose norm is within this of 1 is taken as a rounded unit quaternion and
/// normalised; anything further off is refused as a wrong input. 1 % covers quaternions printed
/// with three decimals.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// A pose in `base`: position (m) and orientation (unit quaternion).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position: Vector3<f64>,
    pub orientation: UnitQuaternion<f64>,
}

impl Pose {
    /// From a rotation matrix and a position.
    pub fn from_matrix(r: &Matrix3<f64>, p: &Vector3<f64>) -> Self {
        let rot = Rotation3::from_matrix_unchecked(*r);
        Pose { position: *p, orientation: UnitQuaternion::from_rotation_matrix(&rot) }
    }

    /// From untrusted numbers: `position` = x, y, z (m); `wxyz` = a quaternion, scalar first.
    /// Rejects NaN/inf and quaternions not within [`QUATERNION_NORM_TOLERANCE`] of unit norm.
    pub fn from_slices(position: &[f64], wxyz: &[f64]) -> Result<Self, RobotError> {
        if position.len() != 3 {
            return Err(RobotError::BadRequest(format!(
                "pose position needs 3 numbers x,y,z, got {}",
                position.len()
            )));
        }
        if wxyz.len() != 4 {
            return Err(RobotError::BadRequest(format!(
                "pose orientation needs 4 numbers w,x,y,z, got {}",
                wxyz.len()
            )));
        }
        check_finite("pose position", position)?;
        check_finite("pose quaternion", wxyz)?;
        let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
        let norm = q.norm();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(RobotError::NonUnitQuaternion {
                what: "pose quaternion".into(),
                norm,
                tolerance: QUATERNION_NORM_TOLERANCE,
            });
        }
        Ok(Pose {
            position: Vector3::new(position[0], position[1], position[2]),
            orientation: UnitQuaternion::from_quaternion(q),
        })
    }

    /// From 7 numbers x, y, z, qw, qx, qy, qz.
    pub fn from_xyz_wxyz(v: &[f64]) -> Result<Self, RobotError> {
        if v.len() != 7 {
            return Err(RobotError::BadRequest(format!(
                "a pose needs 7 numbers x,y,z,qw,qx,qy,qz, got {}",
                v.len()
            )));
        }
        Self::from_slices(&v[..3], &v[3..])
    }

    /// The quaternion as [w, x, y, z], sign chosen so that w ≥ 0 (q and −q are the same rotation).
    pub fn wxyz(&self) -> [f64; 4] {
        let q = self.orientation.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.i, s * q.j, s * q.k]
    }

    /// Position as an array.
    pub fn xyz(&self) -> [f64; 3] {
        [self.position.x, self.position.y, self.position.z]
    }

    /// The rotation matrix.
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        self.orientation.to_rotation_matrix().into_inner()
    }

    /// As an nalgebra isometry.
    pub fn to_isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.position), self.orientation)
    }

    /// From an nalgebra isometry.
    pub fn from_isometry(iso: &Isometry3<f64>) -> Self {
        Pose { position: iso.translation.vector, orientation: iso.rotation }
    }

    /// Position distance (m) and rotation angle (rad) between two poses.
    pub fn distance(&self, other: &Pose) -> (f64, f64) {
        ((self.position - other.position).norm(), self.orientation.angle_to(&other.orientation))
    }
}

/// Re-validates a quaternion that arrived typed as unit (it may have been built unchecked):
/// renormalised if within [`QUATERNION_NORM_TOLERANCE`] of unit norm, refused otherwise.
pub fn checked_unit(what: &str, q: &UnitQuaternion<f64>) -> Result<UnitQuaternion<f64>, RobotError> {
    check_finite(what, q.coords.as_slice())?;
    let norm = q.coords.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(RobotError::NonUnitQuaternion {
            what: what.into(),
            norm,
            tolerance: QUATERNION_NORM_TOLERANCE,
        });
    }
    Ok(UnitQuaternion::from_quaternion(*q.quaternion()))
}

/// The rotation angle of a rotation matrix in [0, π], accurate near 0 and π alike.
pub fn rotation_angle(r: &Matrix3<f64>) -> f64 {
    let w = vee_skew(r);
    let c = 0.5 * (r.trace() - 1.0);
    w.norm().atan2(c)
}

/// `vee((R − Rᵀ)/2)` = sin θ · axis.
#[inline(always)]
fn vee_skew(r: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(r[(2, 1)] - r[(1, 2)], r[(0, 2)] - r[(2, 0)], r[(1, 0)] - r[(0, 1)]) * 0.5
}

/// The rotation vector (axis · angle) of a rotation matrix, robust at every angle including π
/// (where the antisymmetric part vanishes and the axis comes from the symmetric part).
#[inline]
pub fn rotation_log(r: &Matrix3<f64>) -> Vector3<f64> {
    let w = vee_skew(r);
    let s = w.norm();
    let c = 0.5 * (r.trace() - 1.0);
    if c > -0.99 {
        // θ < ~172°: θ / sin θ is well conditioned (→ 1 as θ → 0).
        let theta = s.atan2(c);
        if s < 1e-12 {
            return w;
        }
        return w * (theta / s);
    }
    // Near π: R + Rᵀ = 2 cos θ I + 2 (1 − cos θ) a aᵀ; take the best-conditioned column.
    let theta = s.atan2(c);
    let b = (r + r.transpose()) * 0.5 - Matrix3::identity() * c;
    let d = b.diagonal();
    let k = if d.x >= d.y && d.x >= d.z {
        0
    } else if d.y >= d.z {
        1
    } else {
        2
    };
    let mut a = b.column(k).into_owned();
    let n = a.norm();
    if n < 1e-300 {
        return Vector3::zeros();
    }
    a /= n;
    // Fix the sign with the (small but meaningful) antisymmetric part.
    if a.dot(&w) < 0.0 {
        a = -a;
    }
    a * theta
}
