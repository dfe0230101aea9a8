//! The joint-tracking emulator: limits under random command streams (proptest), the command
//! timeout, convergence, speed ratio, raw and velocity modes, teaching mode, noise, speed, bad
//! input.

use std::time::Instant;

use proptest::prelude::*;
use robot::emulator::{ControlState, EmulatorConfig};
use robot::{Arm, Baxter, Emulator, JointCommand, JointMode, JointVector, RobotError, TeachTarget, DOF};

const HALF_DEGREE: f64 = 0.008726646;

fn emulator(cfg: EmulatorConfig) -> Emulator {
    let b = Baxter::new().unwrap();
    Emulator::new(b.arm(Arm::Left).clone(), &[0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0], cfg).unwrap()
}

#[derive(Debug, Clone)]
enum Op {
    Command(i32, Vec<f64>),
    Partial(usize, f64),
    Ratio(f64),
    Step(f64),
    Silence(f64),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (prop::sample::select(vec![1, 2, 4]), prop::collection::vec(-6.0..6.0f64, DOF))
            .prop_map(|(m, v)| Op::Command(m, v)),
        (0..DOF, -6.0..6.0f64).prop_map(|(i, v)| Op::Partial(i, v)),
        (-0.5..1.5f64).prop_map(Op::Ratio),
        (0.0..0.05f64).prop_map(Op::Step),
        (0.1..0.6f64).prop_map(Op::Silence),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, ..ProptestConfig::default() })]

    /// Whatever arrives, the arm stays within its position and speed limits, tick by tick.
    #[test]
    fn random_command_streams_never_exceed_limits(ops in prop::collection::vec(op(), 1..60)) {
        let mut emu = emulator(EmulatorConfig::default());
        let joints = emu.model().joints().clone();
        let names = Arm::Left.joint_names();
        for o in ops {
            let ticks = match o {
                Op::Command(mode, v) => {
                    emu.command(&JointCommand { mode: JointMode::from_code(mode).unwrap(), names: vec![], values: v }).unwrap();
                    5
                }
                Op::Partial(i, v) => {
                    emu.command(&JointCommand { mode: JointMode::Position, names: vec![names[i].clone()], values: vec![v] }).unwrap();
                    5
                }
                Op::Ratio(r) => { let used = emu.set_speed_ratio(r).unwrap(); prop_assert!((0.0..=1.0).contains(&used)); 1 }
                Op::Step(dt) => (dt * 1000.0) as u64,
                Op::Silence(dt) => (dt * 1000.0) as u64,
            };
            for _ in 0..ticks {
                let before = emu.true_position();
                emu.step_ticks(1);
                let q = emu.true_position();
                let v = emu.true_velocity();
                for i in 0..DOF {
                    prop_assert!(q[i] >= joints[i].lower && q[i] <= joints[i].upper, "joint {i} at {} outside limits", q[i]);
                    prop_assert!(v[i].abs() <= joints[i].max_velocity + 1e-12, "joint {i} speed {}", v[i]);
                    prop_assert!((q[i] - before[i]).abs() <= joints[i].max_velocity * 1e-3 + 1e-12);
                }
            }
        }
        // Then silence: past the 0.2 s timeout the arm holds, comes to rest and stays put.
        emu.step(0.25).unwrap();
        prop_assert_eq!(emu.control(), ControlState::Holding);
        emu.step(3.0).unwrap();
        prop_assert!(emu.true_velocity().iter().all(|v| v.abs() < 1e-6));
        let held = emu.true_position();
        emu.step(2.0).unwrap();
        prop_assert!((0..DOF).all(|i| (emu.true_position()[i] - held[i]).abs() < 1e-9));
    }

    /// A held position target within the limits is reached within 0.5° per joint.
    #[test]
    fn converges_to_a_held_target(target in prop::collection::vec(0.0..1.0f64, DOF), ratio in 0.2..1.0f64) {
        let mut emu = emulator(EmulatorConfig::default());
        emu.set_speed_ratio(ratio).unwrap();
        let j = emu.model().joints().clone();
        let goal: JointVector = std::array::from_fn(|i| j[i].lower + target[i] * (j[i].upper - j[i].lower));
        // Worst case: 6.1 rad at 0.2 × 1.5 rad/s ≈ 20 s.
        let mut done_at = None;
        for k in 0..3000 {
            emu.command(&JointCommand::position_all(&goal)).unwrap();
            emu.step(0.01).unwrap();
            let q = emu.true_position();
            if (0..DOF).all(|i| (q[i] - goal[i]).abs() < HALF_DEGREE) {
                done_at = Some(k);
                break;
            }
        }
        prop_assert!(done_at.is_some(), "did not converge: {:?} vs {:?}", emu.true_position(), goal);
    }
}

#[test]
fn holds_after_the_command_timeout() {
    let mut emu = emulator(EmulatorConfig::default());
    emu.command(&JointCommand::velocity_all(&[0.5, 0.3, -0.4, 0.2, 1.0, -0.5, 0.8])).unwrap();
    emu.step(0.15).unwrap();
    assert_eq!(emu.control(), ControlState::Commanded(JointMode::Velocity));
    assert!(emu.true_velocity().iter().any(|v| v.abs() > 0.1));
    // No more commands: at 0.2 s the arm falls back to holding and comes to rest.
    emu.step(0.1).unwrap();
    assert_eq!(emu.control(), ControlState::Holding);
    emu.step(2.0).unwrap();
    let held = emu.true_position();
    assert!(emu.true_velocity().iter().all(|v| v.abs() < 1e-6));
    emu.step(5.0).unwrap();
    let later = emu.true_position();
    assert!((0..DOF).all(|i| (later[i] - held[i]).abs() < 1e-9), "drifted while holding");
}

#[test]
fn commands_faster_than_5_hz_keep_the_arm_moving() {
    let mut emu = emulator(EmulatorConfig::default());
    let goal = [1.0, -0.2, 0.5, 1.5, 0.5, 0.5, 1.0];
    for _ in 0..20 {
        emu.command(&JointCommand::position_all(&goal)).unwrap();
        emu.step(0.19).unwrap();
        assert_eq!(emu.control(), ControlState::Commanded(JointMode::Position));
    }
}

#[test]
fn speed_ratio_caps_position_mode_and_raw_mode_ignores_it() {
    let goal = [1.5, 0.9, 2.5, 2.5, 2.5, -1.5, 2.5];
    let j = emulator(EmulatorConfig::default()).model().joints().clone();
    let mut pos = emulator(EmulatorConfig::default());
    let mut raw = emulator(EmulatorConfig::default());
    let (mut vmax_pos, mut vmax_raw) = ([0.0f64; DOF], [0.0f64; DOF]);
    for _ in 0..100 {
        pos.command(&JointCommand::position_all(&goal)).unwrap();
        raw.command(&JointCommand::raw_position_all(&goal)).unwrap();
        pos.step(0.01).unwrap();
        raw.step(0.01).unwrap();
        for i in 0..DOF {
            vmax_pos[i] = vmax_pos[i].max(pos.true_velocity()[i].abs());
            vmax_raw[i] = vmax_raw[i].max(raw.true_velocity()[i].abs());
        }
    }
    for i in 0..DOF {
        assert!(vmax_pos[i] <= 0.3 * j[i].max_velocity + 1e-12, "joint {i}: {}", vmax_pos[i]);
        assert!(vmax_raw[i] > 0.5 * j[i].max_velocity, "raw mode joint {i} only reached {}", vmax_raw[i]);
    }
}

#[test]
fn beyond_limit_commands_are_clamped_and_flagged() {
    let mut emu = emulator(EmulatorConfig::default());
    let r = emu.command(&JointCommand::position_all(&[0.0, -3.0, 0.0, 0.5, 0.0, 0.5, 0.0])).unwrap();
    assert!(r.clamped);
    assert_eq!(r.clamped_joints, vec!["left_s1".to_string()]);
    for _ in 0..800 {
        emu.command(&JointCommand::position_all(&[0.0, -3.0, 0.0, 0.5, 0.0, 0.5, 0.0])).unwrap();
        emu.step(0.01).unwrap();
    }
    assert!((emu.true_position()[1] - (-2.147)).abs() < HALF_DEGREE);
    let r = emu.command(&JointCommand::velocity_all(&[0.0, 0.0, 0.0, 0.0, 9.0, 0.0, 0.0])).unwrap();
    assert!(r.clamped && r.clamped_joints == vec!["left_w0".to_string()]);
    let ok = emu.command(&JointCommand::position_all(&[0.0; 7])).unwrap();
    assert!(!ok.clamped);
}

#[test]
fn velocity_mode_stops_at_the_limits() {
    let mut emu = emulator(EmulatorConfig::default());
    for _ in 0..600 {
        emu.command(&JointCommand::velocity_all(&[1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])).unwrap();
        emu.step(0.01).unwrap();
    }
    let q = emu.true_position();
    assert!((q[0] - 1.70167993878).abs() < 1e-3, "s0 at {}", q[0]);
    assert!(emu.true_velocity()[0].abs() < 1e-3);
}

#[test]
fn partial_commands_by_joint_name() {
    let mut emu = emulator(EmulatorConfig::default());
    let start = emu.true_position();
    for _ in 0..300 {
        emu.command(&JointCommand {
            mode: JointMode::Position,
            names: vec!["left_e1".into()],
            values: vec![1.5],
        })
        .unwrap();
        emu.step(0.01).unwrap();
    }
    let q = emu.true_position();
    assert!((q[3] - 1.5).abs() < HALF_DEGREE);
    for i in [0, 1, 2, 4, 5, 6] {
        assert!((q[i] - start[i]).abs() < 1e-9, "joint {i} moved");
    }
}

#[test]
fn bad_commands_are_clear_errors() {
    let mut emu = emulator(EmulatorConfig::default());
    let e = emu.command(&JointCommand::position_all(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])).unwrap_err();
    assert!(matches!(e, RobotError::NonFinite { index: 1, .. }), "{e}");
    let e = emu
        .command(&JointCommand { mode: JointMode::Position, names: vec![], values: vec![0.0; 6] })
        .unwrap_err();
    assert!(matches!(e, RobotError::WrongJointCount { expected: 7, got: 6, .. }), "{e}");
    let e = emu
        .command(&JointCommand {
            mode: JointMode::Position,
            names: vec!["left_s0".into()],
            values: vec![0.0; 2],
        })
        .unwrap_err();
    assert!(matches!(e, RobotError::WrongJointCount { .. }));
    let e = emu
        .command(&JointCommand {
            mode: JointMode::Position,
            names: vec!["right_s0".into()],
            values: vec![0.0],
        })
        .unwrap_err();
    assert!(matches!(e, RobotError::UnknownJoint { .. }) && e.to_string().contains("right_s0"), "{e}");
    let e = emu.command(&JointCommand {
        mode: JointMode::Position,
        names: vec!["left_s0".into(), "left_s0".into()],
        values: vec![0.0; 2],
    });
    assert!(matches!(e, Err(RobotError::DuplicateJoint { .. })));
    let e = emu.command(&JointCommand { mode: JointMode::Torque, names: vec![], values: vec![0.0; 7] });
    assert!(matches!(e, Err(RobotError::UnsupportedMode { mode: 3, .. })));
    assert!(matches!(JointMode::from_code(9), Err(RobotError::UnsupportedMode { mode: 9, .. })));
    assert!(emu.step(f64::NAN).is_err() && emu.step(-1.0).is_err() && emu.step(f64::INFINITY).is_err());
    assert!(emu.set_speed_ratio(f64::NAN).is_err());
    assert_eq!(emu.set_speed_ratio(7.0).unwrap(), 1.0);
    let mut t = TeachTarget { position: nalgebra::Vector3::new(0.5, f64::NAN, 0.2), orientation: None };
    assert!(emu.set_teaching_target(Some(t)).is_err());
    t.position.y = 0.3;
    assert!(emu.set_teaching_target(Some(t)).is_ok());
    // Bad configuration and initial angles.
    let b = Baxter::new().unwrap();
    let bad = EmulatorConfig { command_timeout_s: -1.0, ..EmulatorConfig::default() };
    assert!(matches!(
        Emulator::new(b.arm(Arm::Left).clone(), &[0.0; 7], bad),
        Err(RobotError::InvalidParameter { .. })
    ));
    assert!(matches!(
        Emulator::new(b.arm(Arm::Left).clone(), &[0.0; 3], EmulatorConfig::default()),
        Err(RobotError::WrongJointCount { .. })
    ));
    // The arm was not disturbed by any of it.
    assert_eq!(emu.control(), ControlState::Holding);
}

#[test]
fn noise_is_seeded_and_measurement_only() {
    let cfg = |seed| EmulatorConfig { position_noise_std: 1e-3, seed, ..EmulatorConfig::default() };
    let (mut a, mut b, mut c) = (emulator(cfg(5)), emulator(cfg(5)), emulator(cfg(6)));
    let mut sum2 = 0.0;
    let mut n = 0;
    for _ in 0..200 {
        for e in [&mut a, &mut b, &mut c] {
            e.command(&JointCommand::position_all(&[0.3; 7])).unwrap();
            e.step(0.01).unwrap();
        }
        assert_eq!(a.state(), b.state());
        assert_ne!(a.state().position, c.state().position);
        assert_eq!(a.true_position(), c.true_position());
        for i in 0..DOF {
            let d = a.state().position[i] - a.true_position()[i];
            sum2 += d * d;
            n += 1;
        }
    }
    let std = (sum2 / n as f64).sqrt();
    assert!((0.8e-3..1.2e-3).contains(&std), "noise std {std}");
}

#[test]
fn teaching_mode_follows_the_hand_and_overrides_commands() {
    let b = Baxter::new().unwrap();
    let model = b.arm(Arm::Left);
    let mut emu = emulator(EmulatorConfig::default());
    let q0 = emu.true_position();
    let hand_q: JointVector = std::array::from_fn(|i| q0[i] + if i % 2 == 0 { 0.25 } else { -0.2 });
    let hand = model.fk(&hand_q).unwrap();
    emu.set_teaching(true);
    emu.set_teaching_target(Some(TeachTarget::pose(&hand))).unwrap();
    let r = emu.command(&JointCommand::position_all(&[0.0; 7])).unwrap();
    assert!(r.overridden_by_teaching);
    let joints = model.joints().clone();
    for _ in 0..300 {
        emu.step(0.01).unwrap();
        for i in 0..DOF {
            assert!(emu.true_velocity()[i].abs() <= joints[i].max_velocity);
        }
    }
    let (dp, dr) = emu.gripper_pose().distance(&hand);
    assert!(dp < 1e-3 && dr < 1e-2, "gripper {dp} m / {dr} rad from the hand");
    assert_eq!(emu.control(), ControlState::Teaching);
    // Released: the arm stays where the hand left it, also after leaving teaching mode.
    emu.set_teaching_target(None).unwrap();
    emu.step(1.0).unwrap();
    let released = emu.true_position();
    emu.set_teaching(false);
    assert_eq!(emu.control(), ControlState::Holding);
    emu.step(1.0).unwrap();
    assert!((0..DOF).all(|i| (emu.true_position()[i] - released[i]).abs() < 1e-3));
}

/// CPU time of the calling thread (s): unlike the wall clock it does not count the time other
/// builds on this shared 2-core machine hold the CPU.
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0);
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[test]
fn runs_over_1000_times_faster_than_real_time() {
    // Real-time factor = simulated seconds / seconds of compute; 60 s simulated per mode.
    fn ratio(emu: &mut Emulator, mut chunk: impl FnMut(&mut Emulator)) -> (f64, f64) {
        let (c0, w0) = (thread_cpu_s(), Instant::now());
        chunk(emu);
        (60.0 / (thread_cpu_s() - c0), 60.0 / w0.elapsed().as_secs_f64())
    }
    let mut emu = emulator(EmulatorConfig::default());
    let goal = [1.0, -0.2, 0.5, 1.5, 0.5, 0.5, 1.0];
    let (cpu, wall) = ratio(&mut emu, |e| {
        for _ in 0..6000 {
            e.command(&JointCommand::position_all(&goal)).unwrap();
            e.step(0.01).unwrap();
            std::hint::black_box(e.state());
        }
    });
    // Teaching mode runs FK, a Jacobian and a 7×7 solve in its hand loop: the expensive case.
    let b = Baxter::new().unwrap();
    let hand = b.arm(Arm::Left).fk(&[0.3, -0.4, 0.2, 1.0, 0.1, 1.0, 0.2]).unwrap();
    emu.set_teaching(true);
    emu.set_teaching_target(Some(TeachTarget::pose(&hand))).unwrap();
    let (teach_cpu, teach_wall) = ratio(&mut emu, |e| {
        for _ in 0..6000 {
            e.step(0.01).unwrap();
            std::hint::black_box(e.state());
        }
    });
    eprintln!(
        "emulator speed (simulated / CPU time, wall in brackets): position mode {cpu:.0}x ({wall:.0}x), teaching mode {teach_cpu:.0}x ({teach_wall:.0}x)"
    );
    assert!(cpu >= 1000.0, "position mode only {cpu:.0}x real time");
    assert!(teach_cpu >= 1000.0, "teaching mode only {teach_cpu:.0}x real time");
}

#[test]
fn teaching_with_a_position_only_hand_and_a_refused_quaternion() {
    let b = Baxter::new().unwrap();
    let mut emu = emulator(EmulatorConfig::default());
    let goal = b.arm(Arm::Left).fk(&[0.3, -0.3, 0.2, 1.0, 0.2, 1.0, 0.3]).unwrap();
    emu.set_teaching(true);
    emu.set_teaching_target(Some(TeachTarget { position: goal.position, orientation: None })).unwrap();
    emu.step(4.0).unwrap();
    assert!((emu.gripper_pose().position - goal.position).norm() < 1e-3);
    let bad = nalgebra::UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(3.0, 0.0, 0.0, 0.0));
    let e = emu.set_teaching_target(Some(TeachTarget { position: goal.position, orientation: Some(bad) }));
    assert!(matches!(e, Err(RobotError::NonUnitQuaternion { .. })));
}
