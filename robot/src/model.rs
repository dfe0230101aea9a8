//! The Baxter model: the shipped URDF, its joints and limits, and fast fixed-size kinematics.
//!
//! The URDF (`urdf/baxter.urdf`, written from `shared/baxter/kinematics.md`) is parsed with
//! urdf-rs and loaded into a `k` chain. `k`'s generic chain allocates and locks on every call, too
//! slow for an IK inner loop, so each arm's base→gripper path is flattened into seven constant
//! joint origins (fixed joints folded in) evaluated on stack-allocated nalgebra types. At load the
//! flattened model is cross-checked against `k`'s FK on the same URDF, so the two cannot drift.
//!
//! ```
//! use robot::{Baxter, Arm};
//! let baxter = Baxter::new().unwrap();
//! let pose = baxter.arm(Arm::Left).fk(&[0.0; 7]).unwrap();
//! assert!((pose.position.x - 0.8151).abs() < 1e-3);
//! ```

use nalgebra::{Isometry3, Matrix3, SMatrix, Translation3, Unit, UnitQuaternion, Vector3};

use crate::arm::{Arm, DOF};
use crate::error::{check_finite, RobotError};
use crate::pose::Pose;

/// The URDF shipped with the crate.
pub const BAXTER_URDF: &str = include_str!("../urdf/baxter.urdf");

/// The 6×7 geometric Jacobian: rows are linear velocity (x, y, z) then angular velocity, in `base`.
pub type Jacobian = SMatrix<f64, 6, DOF>;

/// Joint angles of one arm, in chain order s0, s1, e0, e1, w0, w1, w2 (radians).
pub type JointVector = [f64; DOF];

/// One revolute joint's name and limits, as the URDF gives them.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointSpec {
    pub name: String,
    /// Lower position limit (rad).
    pub lower: f64,
    /// Upper position limit (rad).
    pub upper: f64,
    /// Maximum speed (rad/s), the URDF `velocity` limit.
    pub max_velocity: f64,
    /// Maximum effort (N·m).
    pub max_effort: f64,
}

impl JointSpec {
    /// Middle of the range.
    pub fn mid(&self) -> f64 {
        0.5 * (self.lower + self.upper)
    }
    /// Clamps `q` into the range.
    pub fn clamp(&self, q: f64) -> f64 {
        q.clamp(self.lower, self.upper)
    }
}

/// A rigid transform as rotation matrix + translation: cheaper to chain than `Isometry3`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Frame {
    r: Matrix3<f64>,
    t: Vector3<f64>,
}

impl Frame {
    fn from_iso(iso: &Isometry3<f64>) -> Self {
        Frame { r: iso.rotation.to_rotation_matrix().into_inner(), t: iso.translation.vector }
    }
}

/// Joint frames of one FK evaluation: what the Jacobian needs.
#[derive(Debug, Clone, Copy)]
pub struct FkFrames {
    /// Joint axes in `base` (unit).
    pub axis: [Vector3<f64>; DOF],
    /// Joint origins in `base`.
    pub origin: [Vector3<f64>; DOF],
    /// Gripper orientation in `base`.
    pub tip_r: Matrix3<f64>,
    /// Gripper position in `base`.
    pub tip_p: Vector3<f64>,
}

impl FkFrames {
    /// The geometric Jacobian at these frames.
    #[inline]
    pub fn jacobian(&self) -> Jacobian {
        let mut j = Jacobian::zeros();
        for i in 0..DOF {
            let z = self.axis[i];
            let v = z.cross(&(self.tip_p - self.origin[i]));
            j[(0, i)] = v.x;
            j[(1, i)] = v.y;
            j[(2, i)] = v.z;
            j[(3, i)] = z.x;
            j[(4, i)] = z.y;
            j[(5, i)] = z.z;
        }
        j
    }
}

/// One arm: its joints and the flattened base→gripper kinematics.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    arm: Arm,
    joints: [JointSpec; DOF],
    /// Constant transform from the previous joint's rotated frame (or `base`) to joint i's frame,
    /// already rotated so that joint i turns about its local +z.
    origins: [Frame; DOF],
    /// From the last joint's rotated frame to the gripper frame.
    tool: Frame,
}

impl ArmModel {
    /// Which arm this is.
    pub fn arm(&self) -> Arm {
        self.arm
    }

    /// The seven joints in chain order.
    pub fn joints(&self) -> &[JointSpec; DOF] {
        &self.joints
    }

    /// Lower limits.
    pub fn lower(&self) -> JointVector {
        std::array::from_fn(|i| self.joints[i].lower)
    }

    /// Upper limits.
    pub fn upper(&self) -> JointVector {
        std::array::from_fn(|i| self.joints[i].upper)
    }

    /// The middle of every joint range (the IK benchmark's first seed).
    pub fn mid_range(&self) -> JointVector {
        std::array::from_fn(|i| self.joints[i].mid())
    }

    /// Maximum joint speeds (rad/s).
    pub fn max_velocity(&self) -> JointVector {
        std::array::from_fn(|i| self.joints[i].max_velocity)
    }

    /// Index of a joint by its full name (`left_e1`).
    pub fn joint_index(&self, name: &str) -> Result<usize, RobotError> {
        self.joints.iter().position(|j| j.name == name).ok_or_else(|| RobotError::UnknownJoint {
            name: name.to_string(),
            arm: self.arm,
            expected: self.joints.iter().map(|j| j.name.clone()).collect(),
        })
    }

    /// Whether every angle is within its limits (with `slack` rad of tolerance).
    pub fn within_limits(&self, q: &JointVector, slack: f64) -> bool {
        q.iter().zip(&self.joints).all(|(v, j)| *v >= j.lower - slack && *v <= j.upper + slack)
    }

    /// Clamps every angle into its range.
    pub fn clamp(&self, q: &JointVector) -> JointVector {
        std::array::from_fn(|i| self.joints[i].clamp(q[i]))
    }

    /// Validates a joint vector given as a slice: length and finiteness.
    pub fn check_joints(&self, what: &str, q: &[f64]) -> Result<JointVector, RobotError> {
        if q.len() != DOF {
            return Err(RobotError::count(what, DOF, q.len()));
        }
        check_finite(what, q)?;
        Ok(std::array::from_fn(|i| q[i]))
    }

    /// Forward kinematics: the gripper pose in `base`.
    pub fn fk(&self, q: &[f64]) -> Result<Pose, RobotError> {
        let q = self.check_joints("FK joint angles", q)?;
        let (r, p) = self.fk_rp(&q);
        Ok(Pose::from_matrix(&r, &p))
    }

    /// The geometric Jacobian (linear rows first) of the gripper frame in `base`.
    pub fn jacobian(&self, q: &[f64]) -> Result<Jacobian, RobotError> {
        let q = self.check_joints("Jacobian joint angles", q)?;
        Ok(self.frames(&q).jacobian())
    }

    /// Gripper rotation matrix and position, no input checks (hot path).
    #[inline]
    pub fn fk_rp(&self, q: &JointVector) -> (Matrix3<f64>, Vector3<f64>) {
        let mut r = Matrix3::identity();
        let mut p = Vector3::zeros();
        for i in 0..DOF {
            let o = &self.origins[i];
            p += r * o.t;
            r = rot_z(&(r * o.r), q[i]);
        }
        (r * self.tool.r, p + r * self.tool.t)
    }

    /// Every joint frame plus the gripper frame, no input checks (hot path).
    #[inline]
    pub fn frames(&self, q: &JointVector) -> FkFrames {
        let mut r = Matrix3::identity();
        let mut p = Vector3::zeros();
        let mut axis = [Vector3::zeros(); DOF];
        let mut origin = [Vector3::zeros(); DOF];
        for i in 0..DOF {
            let o = &self.origins[i];
            p += r * o.t;
            r *= o.r;
            axis[i] = r.column(2).into_owned();
            origin[i] = p;
            r = rot_z(&r, q[i]);
        }
        FkFrames { axis, origin, tip_r: r * self.tool.r, tip_p: p + r * self.tool.t }
    }

    fn from_urdf(robot: &urdf_rs::Robot, arm: Arm) -> Result<Self, RobotError> {
        let tip = arm.gripper_link();
        // Walk from the gripper link up to the root, then reverse: root → tip.
        let mut path = Vec::new();
        let mut link = tip.clone();
        while let Some(j) = robot.joints.iter().find(|j| j.child.link == link) {
            if path.len() > robot.joints.len() {
                return Err(RobotError::UrdfModel(format!("joint loop above link {tip}")));
            }
            path.push(j);
            link = j.parent.link.clone();
        }
        if path.is_empty() {
            return Err(RobotError::UrdfModel(format!("no joint has child link {tip:?}")));
        }
        if link != "base" {
            return Err(RobotError::UrdfModel(format!(
                "the chain to {tip} starts at link {link:?}, expected base"
            )));
        }
        path.reverse();

        let expected = arm.joint_names();
        let mut pending = Isometry3::identity();
        let mut origins = Vec::with_capacity(DOF);
        let mut joints = Vec::with_capacity(DOF);
        for j in path {
            let o = &j.origin;
            let origin = Isometry3::from_parts(
                Translation3::new(o.xyz[0], o.xyz[1], o.xyz[2]),
                UnitQuaternion::from_euler_angles(o.rpy[0], o.rpy[1], o.rpy[2]),
            );
            match j.joint_type {
                urdf_rs::JointType::Fixed => pending *= origin,
                urdf_rs::JointType::Revolute => {
                    let k = joints.len();
                    if k >= DOF || j.name != expected[k] {
                        return Err(RobotError::UrdfModel(format!(
                            "revolute joint {:?} found where {:?} was expected on the {arm} arm",
                            j.name,
                            expected.get(k).map(String::as_str).unwrap_or("the gripper")
                        )));
                    }
                    let a = Vector3::new(j.axis.xyz[0], j.axis.xyz[1], j.axis.xyz[2]);
                    let a = Unit::try_new(a, 1e-9)
                        .ok_or_else(|| RobotError::UrdfModel(format!("joint {} has a zero axis", j.name)))?;
                    // Turn the joint frame so its axis is +z: Rot(a, q) = Q Rz(q) Qᵀ; Qᵀ is
                    // folded into whatever follows.
                    let qz =
                        UnitQuaternion::rotation_between_axis(&Vector3::z_axis(), &a).unwrap_or_else(|| {
                            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                        });
                    let q_iso = Isometry3::from_parts(Translation3::identity(), qz);
                    origins.push(Frame::from_iso(&(pending * origin * q_iso)));
                    pending = q_iso.inverse();
                    let l = &j.limit;
                    let vals = [l.lower, l.upper, l.velocity, l.effort];
                    check_finite(&format!("URDF limits of {}", j.name), &vals)
                        .map_err(|e| RobotError::UrdfModel(e.to_string()))?;
                    if l.lower >= l.upper || l.velocity <= 0.0 || l.effort <= 0.0 {
                        return Err(RobotError::UrdfModel(format!(
                            "joint {} needs lower < upper and positive velocity and effort limits",
                            j.name
                        )));
                    }
                    joints.push(JointSpec {
                        name: j.name.clone(),
                        lower: l.lower,
                        upper: l.upper,
                        max_velocity: l.velocity,
                        max_effort: l.effort,
                    });
                }
                ref other => {
                    return Err(RobotError::UrdfModel(format!(
                        "joint {} is {other:?}; the Baxter arm model takes only revolute and fixed joints",
                        j.name
                    )))
                }
            }
        }
        if joints.len() != DOF {
            return Err(RobotError::UrdfModel(format!(
                "the {arm} arm has {} revolute joints, expected {DOF}",
                joints.len()
            )));
        }
        Ok(ArmModel {
            arm,
            joints: joints.try_into().expect("length checked"),
            origins: origins.try_into().expect("length checked"),
            tool: Frame::from_iso(&pending),
        })
    }
}

/// `r · Rz(q)`: only the first two columns change.
#[inline(always)]
fn rot_z(r: &Matrix3<f64>, q: f64) -> Matrix3<f64> {
    let (s, c) = q.sin_cos();
    let c0 = r.column(0).into_owned();
    let c1 = r.column(1).into_owned();
    let mut out = *r;
    out.set_column(0, &(c0 * c + c1 * s));
    out.set_column(1, &(c1 * c - c0 * s));
    out
}

/// The two-arm Baxter model.
#[derive(Debug, Clone)]
pub struct Baxter {
    left: ArmModel,
    right: ArmModel,
    urdf: urdf_rs::Robot,
}

impl Baxter {
    /// Loads the shipped URDF and validates the fast kinematics against `k`.
    pub fn new() -> Result<Self, RobotError> {
        Self::from_urdf_str(BAXTER_URDF)
    }

    /// Loads a Baxter-shaped URDF (both arms, joints named `left_s0` … `right_w2`, gripper links
    /// `left_gripper` / `right_gripper`), validating it against `k`'s FK.
    pub fn from_urdf_str(text: &str) -> Result<Self, RobotError> {
        let urdf = urdf_rs::read_from_string(text).map_err(|e| RobotError::UrdfParse(e.to_string()))?;
        if urdf.joints.iter().any(|j| j.mimic.is_some()) {
            // k panics on a mimic joint whose leader is missing; Baxter's arms have none anyway.
            return Err(RobotError::UrdfModel("mimic joints are not supported".into()));
        }
        let baxter = Baxter {
            left: ArmModel::from_urdf(&urdf, Arm::Left)?,
            right: ArmModel::from_urdf(&urdf, Arm::Right)?,
            urdf,
        };
        baxter.validate_against_k()?;
        Ok(baxter)
    }

    /// One arm.
    pub fn arm(&self, arm: Arm) -> &ArmModel {
        match arm {
            Arm::Left => &self.left,
            Arm::Right => &self.right,
        }
    }

    /// The parsed URDF.
    pub fn urdf(&self) -> &urdf_rs::Robot {
        &self.urdf
    }

    /// `k`'s serial chain from `base` to an arm's gripper frame (slow; reference and tooling).
    pub fn k_chain(&self, arm: Arm) -> Result<k::SerialChain<f64>, RobotError> {
        let chain: k::Chain<f64> = k::Chain::from(&self.urdf);
        let end = format!("{}_endpoint", arm.name());
        let node = chain.iter().find(|n| n.joint().name == end).ok_or_else(|| {
            RobotError::UrdfModel(format!("k chain has no joint {end:?} (the gripper frame joint)"))
        })?;
        let serial = k::SerialChain::from_end(node);
        if serial.dof() != DOF {
            return Err(RobotError::UrdfModel(format!("k chain to {end} has {} DOF", serial.dof())));
        }
        Ok(serial)
    }

    /// The gripper pose from `k`'s own FK (reference for tests and validation).
    pub fn k_fk(chain: &k::SerialChain<f64>, q: &JointVector) -> Result<Isometry3<f64>, RobotError> {
        chain.set_joint_positions_unchecked(q);
        chain.update_transforms();
        Ok(chain.end_transform())
    }

    /// Compares the fast FK with `k`'s at a few fixed configurations of each arm.
    fn validate_against_k(&self) -> Result<(), RobotError> {
        for arm in Arm::BOTH {
            let model = self.arm(arm);
            let chain = self.k_chain(arm)?;
            let (lo, hi) = (model.lower(), model.upper());
            let probes: [JointVector; 4] = [
                [0.0; DOF],
                model.mid_range(),
                std::array::from_fn(|i| lo[i] + 0.3 * (hi[i] - lo[i])),
                std::array::from_fn(|i| lo[i] + (0.9 - 0.1 * i as f64) * (hi[i] - lo[i])),
            ];
            for q in probes {
                let k_iso = Self::k_fk(&chain, &q)?;
                let (r, p) = model.fk_rp(&q);
                let pos_err_m = (k_iso.translation.vector - p).norm();
                let k_r = k_iso.rotation.to_rotation_matrix().into_inner();
                let rot_err_rad = crate::pose::rotation_angle(&(k_r.transpose() * r));
                if pos_err_m > 1e-9 || rot_err_rad > 1e-9 {
                    return Err(RobotError::KinematicsMismatch {
                        arm,
                        q: q.to_vec(),
                        pos_err_m,
                        rot_err_rad,
                    });
                }
            }
        }
        Ok(())
    }
}
