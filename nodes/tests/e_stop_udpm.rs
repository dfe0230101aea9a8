//! The emergency stop against the running `baxter_driver` binary, over LCM udpm (live, wall
//! clock): an engaging `E_STOP` brakes the moving arm to zero velocity and holds it there while
//! joint, pose and teaching commands keep arriving; only an `E_STOP` reset lets commands move it
//! again. Run it in a network namespace of its own (multicast on its own port).

use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::registry::{self as reg, LabNode};
use nodes::lcm::Lcm;
use robot::{Arm, Baxter};

const URL: &str = "udpm://239.255.76.67:17931?ttl=0";

/// The driver process, killed if the test ends early.
struct Driver(Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The test's end of the bus: what the driver published, and a way to publish.
struct Probe {
    lcm: Lcm,
    states: Arc<Mutex<Vec<cdsp::JointState>>>,
    heartbeats: Arc<Mutex<Vec<cdsp::Heartbeat>>>,
}

impl Probe {
    fn new() -> Probe {
        let lcm = Lcm::new(URL)
            .expect("LCM on the test's udpm URL (run inside a network namespace with a multicast route)");
        let states = Arc::new(Mutex::new(Vec::new()));
        let heartbeats = Arc::new(Mutex::new(Vec::new()));
        let s = states.clone();
        lcm.subscribe(reg::JOINT_STATE.name(), move |m| {
            if let Ok(js) = cdsp::JointState::decode(&m.data) {
                s.lock().unwrap().push(js);
            }
        })
        .unwrap();
        let hb = heartbeats.clone();
        lcm.subscribe(&reg::heartbeat_of(LabNode::BaxterDriver), move |m| {
            if let Ok(h) = cdsp::Heartbeat::decode(&m.data) {
                hb.lock().unwrap().push(h);
            }
        })
        .unwrap();
        Probe { lcm, states, heartbeats }
    }

    fn publish<M: LcmMessage>(&self, channel: &str, m: &M) {
        self.lcm.publish(channel, &m.encode().unwrap()).unwrap();
    }

    /// For `dur`, calls `every` each 10 ms and handles what arrives in between.
    fn pump(&self, dur: Duration, mut every: impl FnMut(&Probe)) {
        let end = Instant::now() + dur;
        let mut next = Instant::now();
        while Instant::now() < end {
            if Instant::now() >= next {
                every(self);
                next += Duration::from_millis(10);
            }
            let wait = next.saturating_duration_since(Instant::now()).min(Duration::from_millis(10));
            self.lcm.handle_timeout(wait).unwrap();
        }
    }

    fn take_states(&self) -> Vec<cdsp::JointState> {
        std::mem::take(&mut *self.states.lock().unwrap())
    }

    fn last_status(&self) -> String {
        self.heartbeats.lock().unwrap().last().map(|h| h.status.clone()).unwrap_or_default()
    }
}

/// The wrist roll joint.
const W2: usize = 6;

fn joint_command(q: &[f64]) -> cdsp::JointCommand {
    cdsp::JointCommand {
        utime: 0,
        arm: "left".into(),
        mode: cdsp::JointCommand::POSITION,
        num_joints: 7,
        names: Arm::Left.joint_names().to_vec(),
        command: q.to_vec(),
        speed_ratio: 0.5,
    }
}

fn e_stop(engage: bool) -> cdsp::EStop {
    cdsp::EStop { utime: 0, engage, source: "e_stop_udpm test".into(), reason: "a person in the cell".into() }
}

/// The number after `label` in a heartbeat status.
fn count(status: &str, label: &str) -> u64 {
    let at = status.find(label).unwrap_or_else(|| panic!("no {label:?} in {status:?}"));
    status[at + label.len()..].split_whitespace().next().unwrap().trim_end_matches(';').parse().unwrap()
}

#[test]
fn the_driver_holds_on_e_stop_whatever_arrives_until_reset() {
    let probe = Probe::new();
    let child = Command::new(env!("CARGO_BIN_EXE_baxter_driver"))
        .args(["--lcm-url", URL, "--heartbeat-ms", "100", "--test-channels"])
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut driver = Driver(child);

    // Up: states arrive.
    probe.pump(Duration::from_secs(10), |_| {});
    let first = probe.take_states();
    assert!(!first.is_empty(), "no JOINT_STATE from the driver within 10 s");
    let q0 = first.last().unwrap().position.clone();

    // Moving: a joint command 3 rad away on the wrist roll (it turns the gripper in place, so the
    // command stays in the driver's workspace box).
    let mut far = q0.clone();
    far[W2] += 3.0;
    probe.pump(Duration::from_millis(500), |p| p.publish(reg::JOINT_COMMAND.name(), &joint_command(&far)));
    let moving = probe.take_states();
    let v = moving.last().unwrap().velocity[W2];
    assert!(v > 0.3, "the shoulder is not moving before the stop: {v} rad/s");

    // E_STOP, then 1.5 s of joint, pose and teaching commands: all ignored.
    probe.publish(reg::E_STOP.name(), &e_stop(true));
    let model = Baxter::new().unwrap().arm(Arm::Left).clone();
    let elsewhere = model.fk(&[0.3, -0.4, 0.1, 0.9, 0.0, 1.0, 0.2]).unwrap();
    probe.pump(Duration::from_millis(1500), |p| {
        p.publish(reg::JOINT_COMMAND.name(), &joint_command(&far));
        let pc = cdsp::PoseCommand {
            arm: "left".into(),
            position: elsewhere.xyz(),
            orientation: elsewhere.wxyz(),
            ..Default::default()
        };
        p.publish(reg::POSE_COMMAND.name(), &pc);
        let tg = cdsp::TeachGuide {
            arm: "left".into(),
            active: true,
            position: elsewhere.xyz(),
            orientation: elsewhere.wxyz(),
            stiffness: 6.0,
            ..Default::default()
        };
        p.publish(reg::TEACH_GUIDE.name(), &tg);
    });
    let stopped = probe.take_states();
    let first_stop =
        stopped.iter().position(|s| s.mode == cdsp::JointState::E_STOP).expect("no JOINT_STATE says E_STOP");
    assert!(
        stopped[first_stop..].iter().all(|s| s.mode == cdsp::JointState::E_STOP),
        "the stop did not hold"
    );
    // Braking from 0.75 rad/s at 4 rad/s² takes about 0.19 s: after 0.5 s the arm is still.
    let settled: Vec<&cdsp::JointState> =
        stopped[first_stop..].iter().filter(|s| s.utime - stopped[first_stop].utime > 500_000).collect();
    assert!(settled.len() > 50, "only {} states after the stop settled", settled.len());
    let held = settled[0].position.clone();
    for s in &settled {
        assert!(s.velocity.iter().all(|v| v.abs() < 1e-9), "moving while stopped: {:?}", s.velocity);
        let d = s.position.iter().zip(&held).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(d < 1e-9, "the arm moved {d} rad while stopped");
    }
    assert!(far[W2] - held[W2] > 0.5, "the arm went on to the command: w2 = {}", held[W2]);
    let status = probe.last_status();
    assert!(status.starts_with("E_STOP engaged"), "{status}");
    assert!(count(&status, "ignored while stopped") > 100, "{status}");
    assert_eq!(count(&status, "e-stops"), 1, "{status}");

    // Reset: commands are obeyed again.
    probe.publish(reg::E_STOP.name(), &e_stop(false));
    probe.pump(Duration::from_millis(1000), |p| p.publish(reg::JOINT_COMMAND.name(), &joint_command(&far)));
    let after = probe.take_states();
    let last = after.last().unwrap();
    assert_eq!(last.mode, cdsp::JointState::POSITION, "not following commands after the reset");
    assert!(
        last.position[W2] > held[W2] + 0.2,
        "the arm did not move after the reset: {} -> {}",
        held[W2],
        last.position[W2]
    );
    probe.pump(Duration::from_millis(300), |_| {});
    let status = probe.last_status();
    assert!(!status.contains("E_STOP engaged"), "{status}");
    assert_eq!(count(&status, "resets"), 1, "{status}");

    // SESSION_END stops a live driver too.
    probe.publish(reg::SESSION_END.name(), &cdsp::SimClock::new(0, 0));
    let t = Instant::now();
    while t.elapsed() < Duration::from_secs(10) {
        if let Some(st) = driver.0.try_wait().unwrap() {
            assert!(st.success(), "the driver exited with {st}");
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("the driver did not stop on SESSION_END");
}
