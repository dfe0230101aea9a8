//! `cdsp spy --duration S --json` against real traffic on real udpm: known streams from a
//! separate process (Python `lcm` publishing payloads our types encoded: counts, rates, decoded
//! last messages, an unknown type, a fragmented message), crafted datagrams with gaps in their
//! sequence numbers (exact `lost` per sender), heartbeats that stop (stale), and bad arguments.
//! Ports: 7861 (known traffic), 7862 (loss), 7863 (health), 7866 (SIGINT).

#[path = "spy_support/mod.rs"]
mod support;

use lcmtypes::{cdsp, LcmMessage};
use serde_json::{json, Value};
use spy_core::datagram::craft;
use std::net::UdpSocket;
use std::process::Command;
use std::time::Duration;
use support::*;

const UNKNOWN_FINGERPRINT: u64 = 0x0123_4567_89ab_cdef;

fn joint_state(i: usize) -> cdsp::JointState {
    let n = 7;
    cdsp::JointState {
        utime: 1_000_000 + i as i64 * 10_000,
        arm: "left".into(),
        mode: cdsp::JointState::POSITION,
        clamped: i % 2 == 1,
        num_joints: n,
        name: (0..n).map(|j| format!("left_j{j}")).collect(),
        position: (0..n).map(|j| 0.01 * i as f64 + j as f64).collect(),
        velocity: (0..n).map(|j| -(j as f64) * 0.5).collect(),
        effort: vec![0.25; n as usize],
    }
}

fn endpoint_state(i: usize) -> cdsp::EndpointState {
    cdsp::EndpointState {
        utime: i as i64,
        arm: "right".into(),
        position: [0.5, -0.25, i as f64 * 1e-3],
        orientation: [1.0, 0.0, 0.0, 0.0],
        linear_velocity: [0.125, 0.0, 0.0],
        angular_velocity: [0.0, 0.0, -0.5],
        out_of_reach: i % 3 == 0,
    }
}

/// Heartbeat `i` of a node beating every `period_us` of its clock.
fn heartbeat(node: &str, i: usize, period_us: i64) -> cdsp::Heartbeat {
    cdsp::Heartbeat {
        utime: i as i64 * period_us,
        node: node.into(),
        state: cdsp::Heartbeat::RUNNING,
        status: format!("{node} beat {i}"),
        sequence: i as i64,
        received: 10 * i as i64,
        published: 5 * i as i64,
        errors: 0,
    }
}

fn demonstration(i: usize) -> cdsp::Demonstration {
    let n = 2000;
    cdsp::Demonstration {
        utime: i as i64,
        task: "pouring".into(),
        demo_id: i as i64,
        arm: "left".into(),
        num_samples: n as i32,
        num_joints: 7,
        joint_names: (0..7).map(|j| format!("left_j{j}")).collect(),
        t: (0..n).map(|k| k as f64 * 0.01).collect(),
        position: (0..n).map(|k| [k as f64, 1.0, 2.0]).collect(),
        orientation: vec![[1.0, 0.0, 0.0, 0.0]; n],
        joint_angles: (0..n).map(|k| (0..7).map(|j| (k * j) as f64 * 1e-3).collect()).collect(),
    }
}

fn stream<M: LcmMessage>(channel: &str, hz: f64, msgs: &[M]) -> Stream {
    Stream { channel: channel.into(), hz, payloads: msgs.iter().map(|m| m.encode().unwrap()).collect() }
}

#[test]
fn known_traffic_gives_its_counts_rates_types_and_last_values() {
    let dir = tempfile::tempdir().unwrap();
    let url = url(7861);
    let js: Vec<_> = (0..250).map(joint_state).collect();
    let es: Vec<_> = (0..125).map(endpoint_state).collect();
    let hb: Vec<_> = (0..13).map(|i| heartbeat("publisher", i, 200_000)).collect();
    let demo: Vec<_> = (0..5).map(demonstration).collect();
    assert!(demo[0].encode().unwrap().len() > 3 * 65_487, "the demonstration goes in several fragments");
    let mystery: Vec<Vec<u8>> = (0..50u8)
        .map(|i| {
            let mut p = UNKNOWN_FINGERPRINT.to_be_bytes().to_vec();
            p.extend([i; 16]);
            p
        })
        .collect();
    let streams = vec![
        stream("JOINT_STATE", 100.0, &js),
        stream("ENDPOINT_STATE", 50.0, &es),
        stream("HEARTBEAT_PUBLISHER", 5.0, &hb),
        stream("DEMONSTRATION", 2.0, &demo),
        Stream { channel: "MYSTERY".into(), hz: 20.0, payloads: mystery.clone() },
    ];
    let spy = spawn_spy(&url, 4.5, &[]);
    let sent = published(publish(&url, &streams, dir.path()));
    let (r, summary) = spy.finish();

    let total: usize = streams.iter().map(|s| s.payloads.len()).sum();
    for (s, p) in streams.iter().zip(&sent) {
        assert_eq!(p["sent"].as_u64(), Some(s.payloads.len() as u64), "{p}");
        let c = &r["channels"][&s.channel];
        assert_eq!(c["count"].as_u64(), Some(s.payloads.len() as u64), "{}: {c}", s.channel);
        let bytes: usize = s.payloads.iter().map(Vec::len).sum();
        assert_eq!(c["bytes"].as_u64(), Some(bytes as u64), "{}", s.channel);
        // Against the publisher's own send times (its sleeps are late under load), and the plan.
        let hz = c["hz"].as_f64().unwrap();
        let actual =
            (s.payloads.len() - 1) as f64 / (p["last"].as_f64().unwrap() - p["first"].as_f64().unwrap());
        assert!((hz / actual - 1.0).abs() < 0.03, "{}: {hz} Hz measured, {actual} Hz sent", s.channel);
        assert!((hz / s.hz - 1.0).abs() < 0.05, "{}: {hz} Hz measured, {} Hz planned", s.channel, s.hz);
    }
    let last = |ch: &str| &r["channels"][ch]["last"];
    assert_eq!(r["channels"]["JOINT_STATE"]["type"], "cdsp.joint_state_t");
    assert_eq!(last("JOINT_STATE"), &js.last().unwrap().to_json());
    assert_eq!(last("ENDPOINT_STATE"), &es.last().unwrap().to_json());
    assert_eq!(last("HEARTBEAT_PUBLISHER"), &hb.last().unwrap().to_json());
    assert_eq!(last("DEMONSTRATION"), &demo.last().unwrap().to_json());
    for ch in ["JOINT_STATE", "ENDPOINT_STATE", "HEARTBEAT_PUBLISHER", "DEMONSTRATION"] {
        assert_eq!(r["channels"][ch]["undecodable"], 0, "{ch}");
    }
    let m = &r["channels"]["MYSTERY"];
    assert_eq!(
        (m["type"].clone(), m["undecodable"].clone(), m["last"].clone()),
        (json!("0x0123456789abcdef"), json!(50), Value::Null)
    );

    let senders = r["senders"].as_object().unwrap();
    assert_eq!(senders.len(), 1, "one publishing socket: {senders:?}");
    let s = senders.values().next().unwrap();
    assert_eq!(s, &json!({"received": total, "lost": 0, "reordered": 0}));
    let n = &r["nodes"]["publisher"];
    assert_eq!((n["state"].as_str(), n["status"].as_str()), (Some("RUNNING"), Some("publisher beat 12")));
    assert!(summary.contains(" 0 dropped by the kernel"), "{summary}");
    assert!(summary.contains("(0 bad)"), "{summary}");
}

/// A multicast socket of the test's own that sends crafted datagrams to `port`.
fn sender(port: u16) -> (UdpSocket, u16) {
    let s = UdpSocket::bind("0.0.0.0:0").unwrap();
    s.set_multicast_ttl_v4(0).unwrap();
    s.set_multicast_loop_v4(true).unwrap();
    s.connect(("239.255.76.67", port)).unwrap();
    let local = s.local_addr().unwrap().port();
    (s, local)
}

#[test]
fn gaps_in_sequence_numbers_are_lost_messages_of_that_sender() {
    let port = 7862;
    let spy = spawn_spy(&url(port), 2.5, &[]);
    let ((a, a_port), (b, b_port)) = (sender(port), sender(port));
    let send = |s: &UdpSocket, d: &[u8]| {
        s.send(d).unwrap();
        std::thread::sleep(Duration::from_micros(500));
    };
    let skipped = [10u32, 20, 21, 22, 70];
    let big = vec![7u8; 150_000];
    let mut a_complete = 0;
    let mut order: Vec<u32> = (0..100).filter(|s| !skipped.contains(s)).collect();
    let at40 = order.iter().position(|&s| s == 40).unwrap();
    order.swap(at40, at40 + 1); // 41 before 40: reordered, not lost
    for seq in order {
        match seq {
            // A fragmented message whose second fragment never comes: lost as well.
            80 => {
                let f = craft::message(seq, "BIG", &big);
                assert_eq!(f.len(), 3);
                send(&a, &f[0]);
                send(&a, &f[2]);
            }
            90 => {
                for d in craft::message(seq, "BIG", &big) {
                    send(&a, &d);
                }
                a_complete += 1;
            }
            _ => {
                send(&a, &craft::short(seq, "A", &seq.to_be_bytes()));
                a_complete += 1;
            }
        }
    }
    for seq in 1000..1050u32 {
        send(&b, &craft::short(seq, "B", b"b"));
    }
    // Refused, counted, never fatal: a truncated fragment header, no channel terminator, junk.
    send(&b, &craft::message(2000, "BIG", &big)[1][..12]);
    send(&b, b"LC02\0\0\0\x01NO_TERMINATOR");
    send(&b, b"not an LCM datagram");
    let (r, summary) = spy.finish();
    assert_eq!(sender_by_port(&r, a_port), &json!({"received": a_complete, "lost": 6, "reordered": 1}));
    assert_eq!(sender_by_port(&r, b_port), &json!({"received": 50, "lost": 0, "reordered": 0}));
    assert_eq!(r["channels"]["A"]["count"], 93);
    assert_eq!(r["channels"]["BIG"]["count"], 1);
    assert_eq!(r["channels"]["BIG"]["bytes"], 150_000);
    assert!(summary.contains("(3 bad)"), "{summary}");
}

#[test]
fn a_node_whose_heartbeats_stop_is_stale_and_a_live_one_is_not() {
    let dir = tempfile::tempdir().unwrap();
    let url = url(7863);
    let period = 0.5;
    let alpha: Vec<_> = (0..4).map(|i| heartbeat("alpha", i, 500_000)).collect(); // stops after 1.5 s
    let beta: Vec<_> = (0..30).map(|i| heartbeat("beta", i, 500_000)).collect(); // outlives the spy
    let spy = spawn_spy(&url, 5.0, &[]);
    let _publisher = publish(
        &url,
        &[stream("HEARTBEAT_ALPHA", 1.0 / period, &alpha), stream("HEARTBEAT_BETA", 1.0 / period, &beta)],
        dir.path(),
    );
    let (r, _) = spy.finish();
    let (a, b) = (&r["nodes"]["alpha"], &r["nodes"]["beta"]);
    assert_eq!(a["status"], "alpha beat 3");
    assert_eq!(a["stale"], true, "{a}");
    assert!(a["age_s"].as_f64().unwrap() >= 3.0 * period, "{a}");
    assert_eq!(b["stale"], false, "{b}");
    assert!(b["age_s"].as_f64().unwrap() < 3.0 * period, "{b}");
    assert_eq!(b["state"], "RUNNING");
}

#[test]
fn sigint_ends_a_listen_early_with_the_report() {
    let spy = spawn_spy(&url(7866), 600.0, &[]);
    let t = std::time::Instant::now();
    spy.interrupt();
    let (r, summary) = spy.finish();
    assert!(t.elapsed() < Duration::from_secs(10), "{:?}", t.elapsed());
    assert_eq!(r, json!({"channels": {}, "nodes": {}, "senders": {}}));
    assert!(summary.contains("0 datagrams (0 bad)"), "{summary}");
}

#[test]
fn bad_arguments_are_refused_with_the_reason() {
    let run = |args: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_cdsp")).arg("spy").args(args).output().unwrap();
        assert!(!o.status.success(), "{args:?} should fail");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    assert!(run(&["--json"]).contains("give --duration S"));
    assert!(run(&["--lcm-url", "memq://", "--duration", "1", "--json"]).contains("\"memq\" provider"));
    assert!(run(&["--duration", "0", "--json"]).contains("positive number of seconds"));
}
