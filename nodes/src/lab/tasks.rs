//! The lab's three tasks (paper Sect. 5.3), with realistic geometry for Baxter's left arm, and the
//! simulated person's way of demonstrating them.
//!
//! - **wire insertion**: approach above the breadboard, then a straight, oriented insertion
//!   (6 cm down the gripper's axis) at the end;
//! - **block assembly**: approach from above, align the block's yaw, press 8 cm down;
//! - **water pouring**: carry the bottle upright to above the mug, then tilt it by 100°.
//!
//! [`demo_path`] turns a task into one human-like demonstration: minimum-jerk segments through
//! the task's via poses, a speed of its own, a pause, and a small tremor that fades out so every
//! demonstration ends exactly at the goal. Everything is seeded.
//!
//! ```
//! use nodes::lab::tasks::{by_name, demo_path};
//! use rand::SeedableRng;
//! let task = by_name("pouring").unwrap();
//! let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
//! let path = demo_path(&task, &task.start, &mut rng, 0.01);
//! let (_, last) = path.last().unwrap();
//! assert!((last.position - task.goal.position).norm() < 1e-9);
//! ```

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;
use robot::Pose;
use std::f64::consts::PI;

/// A task: its goal, the via poses a person passes through, and where trials start and end.
#[derive(Debug, Clone)]
pub struct Task {
    /// Name used on the command line and in messages.
    pub name: &'static str,
    /// Where every demonstration ends.
    pub goal: Pose,
    /// Poses passed through on the way (in order), the last one just before the goal.
    pub via: Vec<Pose>,
    /// Nominal start of demonstrations and trials.
    pub start: Pose,
    /// Random start offsets: position (m, per axis), orientation (rad).
    pub start_spread: (f64, f64),
    /// Random target offsets around the goal for trials: position (m, per axis), orientation (rad).
    pub target_spread: (f64, f64),
}

fn rpy(r: f64, p: f64, y: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(r, p, y)
}

fn pose(x: f64, y: f64, z: f64, q: UnitQuaternion<f64>) -> Pose {
    Pose { position: Vector3::new(x, y, z), orientation: q }
}

/// Gripper pointing down (its z axis along −z of `base`), turned by `yaw` about the vertical.
fn down(yaw: f64) -> UnitQuaternion<f64> {
    rpy(0.0, 0.0, yaw) * rpy(PI, 0.0, 0.0)
}

/// Gripper horizontal, pointing along +x of `base` (a bottle held upright), turned by `yaw`.
fn forward(yaw: f64) -> UnitQuaternion<f64> {
    rpy(0.0, 0.0, yaw) * rpy(0.0, PI / 2.0, 0.0)
}

/// The three tasks of the paper's robot experiment.
pub fn all() -> Vec<Task> {
    let wire_goal = pose(0.72, 0.42, -0.02, down(0.5));
    let pour_q = forward(0.3) * rpy(0.0, 0.0, 100f64.to_radians());
    vec![
        Task {
            name: "wire-insertion",
            goal: wire_goal,
            via: vec![pose(0.72, 0.42, 0.04, down(0.5))],
            start: pose(0.60, 0.68, 0.20, down(0.1) * rpy(0.25, 0.0, 0.0)),
            start_spread: (0.05, 0.15),
            target_spread: (0.03, 0.12),
        },
        block_assembly(BLOCK_GOAL_YAW),
        Task {
            name: "pouring",
            goal: pose(0.70, 0.42, 0.14, pour_q),
            via: vec![pose(0.70, 0.42, 0.18, forward(0.3))],
            start: pose(0.55, 0.70, 0.05, forward(0.6)),
            start_spread: (0.04, 0.12),
            target_spread: (0.03, 0.12),
        },
    ]
}

/// The yaw (rad) of the block-assembly start: the gripper down, turned by it about the vertical.
pub const BLOCK_START_YAW: f64 = 0.2;
/// The block-assembly goal's yaw (rad): the block turned by −0.7 rad from the start.
///
/// The paper's task, as first built here, turned it the other way, to +π/2
/// ([`BLOCK_GOAL_YAW_EARLIER`]): on the branch the demonstrations follow that ends with the wrist
/// roll w2 on its lower limit, and a driver whose IK fell back to global IK then swung the arm
/// 30–80 cm through the workspace on every trial. The driver's follower no longer does
/// (docs/lab.md, "IK branch switches"); `block_goal_yaw` in the demonstrator's settings selects
/// the goal turn of a session.
pub const BLOCK_GOAL_YAW: f64 = -0.5;
/// The earlier block-assembly goal yaw: +π/2.
pub const BLOCK_GOAL_YAW_EARLIER: f64 = PI / 2.0;

/// Block assembly with the block's goal turned to `goal_yaw` (rad about the vertical): approach
/// from above, turning 4/7 of the way by the first via pose, align, press 8 cm down.
pub fn block_assembly(goal_yaw: f64) -> Task {
    // Written so that the default (−0.5) gives exactly −0.2, the via of the default session.
    let via_yaw = goal_yaw + 0.3 * (BLOCK_START_YAW - goal_yaw) / 0.7;
    Task {
        name: "block-assembly",
        goal: pose(0.68, 0.30, -0.06, down(goal_yaw)),
        via: vec![pose(0.66, 0.34, 0.10, down(via_yaw)), pose(0.68, 0.30, 0.02, down(goal_yaw))],
        start: pose(0.55, 0.62, 0.22, down(BLOCK_START_YAW)),
        start_spread: (0.05, 0.15),
        target_spread: (0.03, 0.12),
    }
}

/// The task with this name.
pub fn by_name(name: &str) -> Option<Task> {
    all().into_iter().find(|t| t.name == name)
}

/// Names of every task, comma separated (for error messages).
pub fn names() -> String {
    all().iter().map(|t| t.name).collect::<Vec<_>>().join(", ")
}

/// A random pose around `p`: each position axis uniform in ±`dp`, orientation turned by an angle
/// uniform in [0, `da`] about a random axis.
pub fn jitter(p: &Pose, dp: f64, da: f64, rng: &mut impl Rng) -> Pose {
    let d = Vector3::new(rng.gen_range(-dp..=dp), rng.gen_range(-dp..=dp), rng.gen_range(-dp..=dp));
    let axis = loop {
        let a = Vector3::new(rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0), rng.gen_range(-1.0..1.0));
        if a.norm() > 0.1 && a.norm() <= 1.0 {
            break nalgebra::Unit::new_normalize(a);
        }
    };
    let angle = rng.gen_range(0.0..=da);
    Pose {
        position: p.position + d,
        orientation: UnitQuaternion::from_axis_angle(&axis, angle) * p.orientation,
    }
}

fn min_jerk(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}

/// One human-like demonstration from `start` to the task's goal, sampled every `dt` seconds:
/// minimum-jerk segments through the via poses at a speed of its own (0.07–0.11 m/s, at least
/// 1.2 s a segment), a 0.2–0.6 s pause at a random via pose, and a 1–2 mm, 6–10 Hz tremor that
/// fades out before the end. The last sample is exactly the goal.
pub fn demo_path(task: &Task, start: &Pose, rng: &mut impl Rng, dt: f64) -> Vec<(f64, Pose)> {
    let mut knots = vec![*start];
    knots.extend(task.via.iter().copied());
    knots.push(task.goal);
    let speed = rng.gen_range(0.07..0.11);
    let pause_at = rng.gen_range(1..knots.len());
    let pause = rng.gen_range(0.2..0.6);
    let tremor_amp = rng.gen_range(0.001..0.002);
    let tremor_hz = rng.gen_range(6.0..10.0);
    // 6.28, not τ: the range decides every sampled phase, so every demonstration of a seed.
    #[allow(clippy::approx_constant)]
    let phase = Vector3::new(rng.gen_range(0.0..6.28), rng.gen_range(0.0..6.28), rng.gen_range(0.0..6.28));
    // Segment schedule: (t0, duration, from, to), with the pause as a zero-motion segment.
    let mut segs = Vec::new();
    let mut t = 0.0;
    for i in 1..knots.len() {
        let (a, b) = (knots[i - 1], knots[i]);
        let ang = a.orientation.angle_to(&b.orientation);
        let dur = ((b.position - a.position).norm() / speed).max(ang / 0.8).max(1.2);
        segs.push((t, dur, a, b));
        t += dur;
        if i == pause_at && i < knots.len() - 1 {
            segs.push((t, pause, b, b));
            t += pause;
        }
    }
    let total = t;
    let n = (total / dt).ceil() as usize;
    let mut out = Vec::with_capacity(n + 1);
    for k in 0..=n {
        let t = (k as f64 * dt).min(total);
        let (t0, dur, a, b) = *segs.iter().rev().find(|s| s.0 <= t).unwrap_or(&segs[0]);
        let s = min_jerk((t - t0) / dur);
        let mut p = a.position + (b.position - a.position) * s;
        let q = a.orientation.slerp(&b.orientation, s);
        // Tremor fades out over the last 30 % of the motion so the demo ends at the goal.
        let fade = ((total - t) / (0.3 * total)).clamp(0.0, 1.0);
        let w = 2.0 * PI * tremor_hz * t;
        p += tremor_amp
            * fade
            * Vector3::new((w + phase.x).sin(), (w * 1.3 + phase.y).sin(), (w * 0.7 + phase.z).sin());
        out.push((t, Pose { position: p, orientation: q }));
        if t >= total {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use robot::{Arm, AttemptBudget, Baxter, IkOptions, IkTarget};

    #[test]
    fn every_task_pose_is_reachable_by_the_left_arm() {
        let b = Baxter::new().unwrap();
        let arm = b.arm(Arm::Left);
        for t in all() {
            let mut poses = vec![t.start, t.goal];
            poses.extend(t.via.iter().copied());
            for p in poses {
                let r = arm.ik_global(
                    &IkTarget::Pose(p),
                    None,
                    &mut AttemptBudget::new(200),
                    &IkOptions::default(),
                );
                assert!(r.is_ok(), "{}: {:?} unreachable: {:?}", t.name, p, r.err());
            }
        }
    }

    /// Follows a task's nominal demonstration with tracking IK from the start the demonstrator
    /// would use, and returns the smallest distance (rad) of any joint to its limits at the goal.
    fn goal_limit_margin(t: &Task) -> f64 {
        let b = Baxter::new().unwrap();
        let arm = b.arm(Arm::Left);
        let opts = IkOptions { limit_margin: 0.05, ..IkOptions::default() };
        let mut q = arm
            .ik_global(
                &IkTarget::Pose(t.start),
                Some(&crate::lab::driver::NEUTRAL),
                &mut AttemptBudget::new(60),
                &opts,
            )
            .unwrap()
            .q;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for (_, p) in demo_path(t, &t.start, &mut rng, 0.05) {
            q = arm
                .ik_tracking(&IkTarget::Pose(p), &q, &IkOptions::default())
                .unwrap_or_else(|e| panic!("{}: tracking IK lost the demonstration at {p:?}: {e}", t.name))
                .q;
        }
        let (lo, hi) = (arm.lower(), arm.upper());
        (0..7).map(|i| (q[i] - lo[i]).min(hi[i] - q[i])).fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn the_block_assembly_builder_gives_the_default_geometry() {
        let t = block_assembly(BLOCK_GOAL_YAW);
        assert_eq!(t.via[0].orientation, down(-0.2), "the default session's via pose, to the bit");
        assert_eq!(t.goal.orientation, down(-0.5));
        let earlier = block_assembly(BLOCK_GOAL_YAW_EARLIER);
        let yaw = |q: &UnitQuaternion<f64>| (q * rpy(PI, 0.0, 0.0).inverse()).euler_angles().2;
        assert!((yaw(&earlier.goal.orientation) - PI / 2.0).abs() < 1e-12);
        assert!((yaw(&earlier.via[0].orientation) - (0.2 + (PI / 2.0 - 0.2) * 4.0 / 7.0)).abs() < 1e-12);
    }

    #[test]
    fn block_assembly_ends_with_every_joint_off_its_limits() {
        // Trial targets are the goal turned by up to 0.12 rad: a goal closer than that to a limit
        // on the demonstrated IK branch sends the arm to another branch mid-trial. Wire insertion
        // (w2) and pouring (w1) still end on a limit (docs/lab.md, "IK branch switches").
        let m = goal_limit_margin(&by_name("block-assembly").unwrap());
        assert!(m > 0.3, "block-assembly: a joint ends {m:.3} rad from its limit");
    }

    #[test]
    fn demo_paths_are_smooth_seeded_and_end_at_the_goal() {
        for t in all() {
            let mut r1 = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let mut r2 = rand_chacha::ChaCha8Rng::seed_from_u64(3);
            let a = demo_path(&t, &t.start, &mut r1, 0.01);
            let b = demo_path(&t, &t.start, &mut r2, 0.01);
            assert_eq!(a.len(), b.len());
            assert!(a.len() > 200, "{}: {} samples", t.name, a.len());
            let last = a.last().unwrap().1;
            assert!((last.position - t.goal.position).norm() < 1e-9);
            assert!(last.orientation.angle_to(&t.goal.orientation) < 1e-9);
            for w in a.windows(2) {
                let v = (w[1].1.position - w[0].1.position).norm() / 0.01;
                assert!(v < 0.5, "{}: speed {v} m/s", t.name);
            }
        }
        let pour = by_name("pouring").unwrap();
        let tilt = pour.via[0].orientation.angle_to(&pour.goal.orientation);
        assert!(tilt >= 90f64.to_radians(), "pouring tilts by {} deg", tilt.to_degrees());
    }
}
