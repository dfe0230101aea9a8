//! Lockstep simulated time across processes over udpm: a clock-owning master and two followers
//! that also talk to each other. Two runs give the same sequence of payloads on every channel.
//! The comparison uses a recorder that is itself a lockstep follower (so it never falls behind).
//! `lcm-logger` interoperability is tested in `logs.rs`, its queue (which unpatched keeps LCM's
//! default of 30 messages and drops when descheduled) in `lcm_logger_queue.rs`. Ports: 7821, 7822.

use integration_tests::{udpm_url, wait_until, ChildGuard};
use nodes::lcm::Lcm;
use nodes::runtime::lockstep::run_follower;
use nodes::runtime::{Context, Node};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::Duration;

struct Recorder(Arc<Mutex<BTreeMap<String, Vec<Vec<u8>>>>>);

impl Node for Recorder {
    fn name(&self) -> &str {
        "recorder"
    }
    fn subscriptions(&self) -> Vec<String> {
        ["STATE", "CMD_A", "CMD_B", "PEER_A", "PEER_B"].iter().map(|s| s.to_string()).collect()
    }
    fn on_message(&mut self, _ctx: &mut Context<'_>, ch: &str, d: &[u8]) -> Result<(), String> {
        self.0.lock().unwrap().entry(ch.to_string()).or_default().push(d.to_vec());
        Ok(())
    }
}

fn session(port: u16) -> BTreeMap<String, Vec<Vec<u8>>> {
    let url = udpm_url(port);
    let got = Arc::new(Mutex::new(BTreeMap::new()));
    let lcm = Arc::new(Lcm::new(&url).unwrap());
    let rec = {
        let (g, l) = (got.clone(), lcm.clone());
        std::thread::spawn(move || run_follower(Recorder(g), 0, l, Arc::new(AtomicBool::new(false))).unwrap())
    };
    let exe = env!("CARGO_BIN_EXE_lockstep_peer");
    let fa = ChildGuard(Command::new(exe).args(["follower", &url, "a"]).stderr(Stdio::inherit()).spawn().unwrap());
    let fb = ChildGuard(Command::new(exe).args(["follower", &url, "b"]).spawn().unwrap());
    let status = Command::new(exe).args(["master", &url, "300", "a", "b", "recorder"]).status().unwrap();
    assert!(status.success(), "master failed");
    for mut f in [fa, fb] {
        assert!(wait_until(Duration::from_secs(5), || matches!(f.0.try_wait(), Ok(Some(_)))), "followers end with the session");
    }
    let stats = rec.join().unwrap();
    assert_eq!(stats.errors, 0);
    let m = got.lock().unwrap().clone();
    m
}

#[test]
fn two_lockstep_sessions_publish_identical_channels() {
    let a = session(7821);
    let b = session(7822);
    for ch in ["STATE", "CMD_A", "CMD_B", "PEER_A", "PEER_B"] {
        assert!(a.get(ch).is_some_and(|v| v.len() >= 299), "{ch}: {:?}", a.get(ch).map(|v| v.len()));
    }
    // Warm-up repeats depend on start-up timing; everything from tick 0 on must match.
    let strip = |m: &BTreeMap<String, Vec<Vec<u8>>>| {
        let mut m = m.clone();
        m.remove("SIM_ACK");
        if let Some(v) = m.get_mut("SIM_CLOCK") {
            v.retain(|d| <lcmtypes::cdsp::SimClock as lcmtypes::LcmMessage>::decode(d).map(|c| c.tick >= 0).unwrap_or(false));
        }
        m
    };
    let (sa, sb) = (strip(&a), strip(&b));
    for (ch, va) in &sa {
        let vb = sb.get(ch).cloned().unwrap_or_default();
        let first = va.iter().zip(&vb).position(|(x, y)| x != y);
        assert!(
            va.len() == vb.len() && first.is_none(),
            "lockstep sessions must be deterministic channel by channel: {ch}: {} vs {} messages, first difference at {first:?}",
            va.len(),
            vb.len()
        );
    }
    assert_eq!(sa.keys().collect::<Vec<_>>(), sb.keys().collect::<Vec<_>>());
}
