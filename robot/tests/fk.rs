//! Forward kinematics: the published check value, the left/right mirror symmetry, the Jacobian
//! against finite differences, and the fast FK against `k`'s FK on the same URDF.

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::{Arm, Baxter, JointVector, DOF};

fn random_q(model: &robot::ArmModel, rng: &mut ChaCha8Rng) -> JointVector {
    let (lo, hi) = (model.lower(), model.upper());
    std::array::from_fn(|i| rng.gen_range(lo[i]..=hi[i]))
}

#[test]
fn left_gripper_at_zero_matches_published_check_value() {
    let b = Baxter::new().unwrap();
    let p = b.arm(Arm::Left).fk(&[0.0; DOF]).unwrap();
    let expected = Vector3::new(0.8151, 1.0101, 0.3210);
    assert!((p.position - expected).norm() < 1e-3, "left gripper at q=0: {:?}", p.position);
    let r = b.arm(Arm::Right).fk(&[0.0; DOF]).unwrap();
    let mirrored = Vector3::new(0.8151, -1.0101, 0.3210);
    assert!((r.position - mirrored).norm() < 1e-3, "right gripper at q=0: {:?}", r.position);
}

#[test]
fn right_arm_mirrors_left() {
    let b = Baxter::new().unwrap();
    let (left, right) = (b.arm(Arm::Left), b.arm(Arm::Right));
    let s = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..200 {
        let ql = random_q(left, &mut rng);
        let qr = [-ql[0], ql[1], -ql[2], ql[3], -ql[4], ql[5], -ql[6]];
        let pl = left.fk(&ql).unwrap();
        let pr = right.fk(&qr).unwrap();
        let p_expected = Vector3::new(pl.position.x, -pl.position.y, pl.position.z);
        assert!((pr.position - p_expected).norm() < 1e-9, "position mirror at {ql:?}");
        let r_expected = s * pl.rotation_matrix() * s;
        assert!((pr.rotation_matrix() - r_expected).norm() < 1e-9, "rotation mirror at {ql:?}");
    }
}

#[test]
fn fast_fk_matches_k_fk() {
    let b = Baxter::new().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for arm in Arm::BOTH {
        let model = b.arm(arm);
        let chain = b.k_chain(arm).unwrap();
        for _ in 0..200 {
            let q = random_q(model, &mut rng);
            let k_iso = Baxter::k_fk(&chain, &q).unwrap();
            let ours = model.fk(&q).unwrap();
            assert!((k_iso.translation.vector - ours.position).norm() < 1e-12);
            assert!(k_iso.rotation.angle_to(&ours.orientation) < 1e-9);
        }
    }
}

#[test]
fn jacobian_matches_k_and_finite_differences() {
    let b = Baxter::new().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for arm in Arm::BOTH {
        let model = b.arm(arm);
        let chain = b.k_chain(arm).unwrap();
        for _ in 0..50 {
            let q = random_q(model, &mut rng);
            let j = model.jacobian(&q).unwrap();
            chain.set_joint_positions_unchecked(&q);
            let jk = k::jacobian(&chain);
            for r in 0..6 {
                for c in 0..DOF {
                    assert!(
                        (j[(r, c)] - jk[(r, c)]).abs() < 1e-10,
                        "J[{r},{c}] ours {} k {}",
                        j[(r, c)],
                        jk[(r, c)]
                    );
                }
            }
            // Central differences of position and of the rotation (as a rotation vector).
            let h = 1e-6;
            let p0 = model.fk(&q).unwrap();
            for c in 0..DOF {
                let mut qp = q;
                let mut qm = q;
                qp[c] += h;
                qm[c] -= h;
                let (pp, pm) = (model.fk(&qp).unwrap(), model.fk(&qm).unwrap());
                let dp = (pp.position - pm.position) / (2.0 * h);
                let dr = (pp.orientation * pm.orientation.inverse()).scaled_axis() / (2.0 * h);
                for r in 0..3 {
                    assert!((dp[r] - j[(r, c)]).abs() < 1e-6);
                    assert!((dr[r] - j[(r + 3, c)]).abs() < 1e-6);
                }
            }
            let _ = p0;
        }
    }
}

#[test]
fn model_carries_published_limits_speeds_and_efforts() {
    let b = Baxter::new().unwrap();
    for arm in Arm::BOTH {
        let j = b.arm(arm).joints();
        let names: Vec<&str> = j.iter().map(|j| j.name.as_str()).collect();
        assert_eq!(names, arm.joint_names().iter().map(String::as_str).collect::<Vec<_>>());
        assert_eq!((j[1].lower, j[1].upper), (-2.147, 1.047));
        assert_eq!((j[3].lower, j[3].upper), (-0.05, 2.618));
        assert_eq!(j[1].max_effort, 100.0);
        assert_eq!(j[0].max_velocity, 1.5);
        assert_eq!(j[6].max_velocity, 4.0);
        assert_eq!(j[6].max_effort, 15.0);
    }
}

#[test]
fn urdf_has_every_frame_of_the_arm() {
    let b = Baxter::new().unwrap();
    let links: Vec<&str> = b.urdf().links.iter().map(|l| l.name.as_str()).collect();
    for side in ["left", "right"] {
        for l in ["arm_mount", "upper_shoulder", "wrist", "hand", "gripper_base", "gripper"] {
            assert!(links.contains(&format!("{side}_{l}").as_str()), "missing link {side}_{l}");
        }
    }
    assert!(links.contains(&"base") && links.contains(&"torso"));
}

#[test]
fn bad_fk_input_is_an_error() {
    let b = Baxter::new().unwrap();
    let a = b.arm(Arm::Left);
    assert!(matches!(a.fk(&[0.0; 6]), Err(robot::RobotError::WrongJointCount { .. })));
    assert!(matches!(
        a.fk(&[0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]),
        Err(robot::RobotError::NonFinite { index: 2, .. })
    ));
    assert!(matches!(a.jacobian(&[f64::INFINITY; 7]), Err(robot::RobotError::NonFinite { .. })));
    // A URDF that is not Baxter-shaped is refused with a reason.
    assert!(matches!(
        Baxter::from_urdf_str("<robot name=\"x\"><link name=\"base\"/></robot>"),
        Err(robot::RobotError::UrdfModel(_))
    ));
    assert!(matches!(Baxter::from_urdf_str("not xml"), Err(robot::RobotError::UrdfParse(_))));
}
