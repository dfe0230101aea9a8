//! Lockstep simulated time across processes over udpm: a clock-owning master and two followers
//! that also talk to each other. Two runs give the same sequence of payloads on every channel.
//! The comparison uses a recorder that is itself a lockstep follower (so it never falls behind).
//! `lcm-logger` interoperability is tested in `logs.rs`, its queue (which unpatched keeps LCM's
//! default of 30 messages and drops when descheduled) in `lcm_logger_queue.rs`. Both ack paths
//! are tested: on the session URL, and on a URL of their own (the nodes' default), where the
//! master completes a tick by counting messages. Ports: 7821, 7822, 7823 (shared acks); 7824, 7826 with
//! their ack ports 7825, 7827.

use integration_tests::{udpm_url, wait_until, ChildGuard};
use nodes::lcm::Lcm;
use nodes::runtime::lockstep::{run_follower_host, AckPath, FollowerHooks};
use nodes::runtime::NodeHost;
use nodes::runtime::{Context, Node, Raw};
use nodes::NodeError;
use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

struct Recorder(Arc<Mutex<BTreeMap<String, Vec<Vec<u8>>>>>);

impl Node for Recorder {
    type Input = Raw;
    fn name(&self) -> &str {
        "recorder"
    }
    fn subscriptions(&self) -> Vec<String> {
        ["STATE", "CMD_A", "CMD_B", "PEER_A", "PEER_B"].iter().map(|s| s.to_string()).collect()
    }
    fn on_message(&mut self, _ctx: &mut Context<'_>, m: Raw) -> Result<(), NodeError> {
        self.0.lock().unwrap().entry(m.channel).or_default().push(m.data);
        Ok(())
    }
}

/// One session on `port`; acks on `ack_port` if given. Also returns how many acks were heard on
/// the session URL.
fn session(port: u16, ack_port: Option<u16>) -> (BTreeMap<String, Vec<Vec<u8>>>, usize) {
    let url = udpm_url(port);
    let ack_url = ack_port.map(udpm_url).unwrap_or_default();
    let got = Arc::new(Mutex::new(BTreeMap::new()));
    let lcm = Arc::new(Lcm::new(&url).unwrap());
    let acks_heard = Arc::new(AtomicUsize::new(0));
    {
        // Dispatched by the recorder's thread, which handles this LCM.
        let n = acks_heard.clone();
        lcm.subscribe("SIM_ACK", move |_| {
            n.fetch_add(1, Ordering::Relaxed);
        })
        .unwrap();
    }
    let acks = match ack_port {
        Some(_) => AckPath::Separate(Arc::new(Lcm::new(&ack_url).unwrap())),
        None => AckPath::Shared,
    };
    let rec = {
        let (g, l) = (got.clone(), lcm.clone());
        let host = NodeHost::new(Recorder(g), 0);
        std::thread::spawn(move || {
            run_follower_host(host, l, &acks, &FollowerHooks::default(), Arc::new(AtomicBool::new(false)))
                .unwrap()
        })
    };
    let exe = env!("CARGO_BIN_EXE_lockstep_peer");
    let peer = |args: &[&str]| {
        let mut c = Command::new(exe);
        c.args(args).env("LOCKSTEP_ACK_URL", &ack_url).stderr(Stdio::inherit());
        c
    };
    let fa = ChildGuard(peer(&["follower", &url, "a"]).spawn().unwrap());
    let fb = ChildGuard(peer(&["follower", &url, "b"]).spawn().unwrap());
    let status = peer(&["master", &url, "300", "a", "b", "recorder"]).status().unwrap();
    assert!(status.success(), "master failed");
    for mut f in [fa, fb] {
        assert!(
            wait_until(Duration::from_secs(5), || matches!(f.0.try_wait(), Ok(Some(_)))),
            "followers end with the session"
        );
    }
    let stats = rec.join().unwrap();
    assert_eq!(stats.errors, 0);
    let m = got.lock().unwrap().clone();
    (m, acks_heard.load(Ordering::Relaxed))
}

#[test]
fn two_lockstep_sessions_publish_identical_channels() {
    let (a, acks) = session(7821, None);
    let (b, _) = session(7822, None);
    assert!(acks >= 3 * 300, "the acks are on the session URL: {acks}");
    assert_identical(&a, &b);
}

#[test]
fn with_acks_on_their_own_url_sessions_are_identical_and_acks_stay_off_the_session_url() {
    let (a, acks) = session(7824, Some(7825));
    let (b, _) = session(7826, Some(7827));
    assert_eq!(acks, 0, "no ack on the session URL");
    assert_identical(&a, &b);
    let (shared, _) = session(7823, None);
    assert_eq!(shared.get("STATE"), a.get("STATE"), "both ack paths give the same session");
}

fn assert_identical(a: &BTreeMap<String, Vec<Vec<u8>>>, b: &BTreeMap<String, Vec<Vec<u8>>>) {
    for ch in ["STATE", "CMD_A", "CMD_B", "PEER_A", "PEER_B"] {
        assert!(a.get(ch).is_some_and(|v| v.len() >= 299), "{ch}: {:?}", a.get(ch).map(|v| v.len()));
    }
    // Warm-up repeats depend on start-up timing; everything from tick 0 on must match.
    let strip = |m: &BTreeMap<String, Vec<Vec<u8>>>| {
        let mut m = m.clone();
        m.remove("SIM_ACK");
        if let Some(v) = m.get_mut("SIM_CLOCK") {
            v.retain(|d| {
                <lcmtypes::cdsp::SimClock as lcmtypes::LcmMessage>::decode(d)
                    .map(|c| c.tick >= 0)
                    .unwrap_or(false)
            });
        }
        m
    };
    let (sa, sb) = (strip(a), strip(b));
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
