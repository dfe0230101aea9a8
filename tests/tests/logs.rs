//! LCM logs across tools: `lcm-logger` records what Rust publishes and our reader reads it back
//! exactly; a log Rust wrote is played by `lcm-logplayer` and received by a Rust subscriber.
//! Ports: 7801, 7802.

use integration_tests::{udpm_url, wait_until, ChildGuard};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::eventlog::{EventLog, LogEvent};
use nodes::lcm::Lcm;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::Duration;

fn messages() -> Vec<(String, Vec<u8>)> {
    (0..40)
        .map(|i| {
            if i % 2 == 0 {
                ("SIM_CLOCK".to_string(), cdsp::SimClock::new(1_000 * i, i).encode().unwrap())
            } else {
                let hb = cdsp::Heartbeat {
                    utime: 1_000 * i,
                    node: format!("node-{i}"),
                    state: cdsp::Heartbeat::RUNNING,
                    status: "ok ✓".into(),
                    sequence: i,
                    received: 3 * i,
                    published: 2 * i,
                    errors: 0,
                };
                ("HEARTBEAT_TEST".to_string(), hb.encode().unwrap())
            }
        })
        .collect()
}

#[test]
fn lcm_logger_records_what_rust_publishes() {
    let url = udpm_url(7801);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rec.lcmlog");
    let mut logger = ChildGuard(
        integration_tests::logger_command(&url, &path)
            .spawn()
            .expect("lcm-logger (apt-get install liblcm-bin; tools/test installs it)"),
    );
    let lcm = Lcm::new(&url).unwrap();
    // Wait until the logger is listening: publish probes until one lands in the file.
    assert!(
        wait_until(Duration::from_secs(10), || {
            lcm.publish("PROBE", b"p").unwrap();
            std::fs::metadata(&path).map(|m| m.len() > 0).unwrap_or(false)
        }),
        "lcm-logger never recorded anything"
    );
    let sent = messages();
    for (ch, data) in &sent {
        lcm.publish(ch, data).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    std::thread::sleep(Duration::from_millis(300));
    logger.interrupt(Duration::from_secs(3));

    let events = EventLog::open(&path).unwrap().read_all().unwrap();
    let got: Vec<(String, Vec<u8>)> =
        events.iter().filter(|e| e.channel != "PROBE").map(|e| (e.channel.clone(), e.data.clone())).collect();
    assert_eq!(got, sent, "the log must hold exactly what was published, in order");
    assert!(events.windows(2).all(|w| w[0].timestamp <= w[1].timestamp && w[0].eventnum < w[1].eventnum));
    // And every payload decodes back to our type.
    for e in events.iter().filter(|e| e.channel == "HEARTBEAT_TEST") {
        cdsp::Heartbeat::decode(&e.data).unwrap();
    }
}

#[test]
fn lcm_logplayer_plays_a_log_rust_wrote() {
    let url = udpm_url(7802);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("play.lcmlog");
    let sent = messages();
    {
        let mut w = EventLog::create(&path).unwrap();
        for (i, (ch, data)) in sent.iter().enumerate() {
            w.write(&LogEvent {
                eventnum: 0,
                timestamp: 1_000_000 + 1_000 * i as i64,
                channel: ch.clone(),
                data: data.clone(),
            })
            .unwrap();
        }
    }
    let lcm = Arc::new(Lcm::new(&url).unwrap());
    let got = Arc::new(Mutex::new(Vec::new()));
    let g = got.clone();
    lcm.subscribe_pattern(".*", move |m| g.lock().unwrap().push((m.channel.clone(), m.data.clone())))
        .unwrap();
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (l2, s2) = (lcm.clone(), stop.clone());
    let handler = std::thread::spawn(move || {
        while !s2.load(std::sync::atomic::Ordering::Relaxed) {
            l2.handle_timeout(Duration::from_millis(20)).unwrap();
        }
    });
    let status = Command::new("lcm-logplayer")
        .arg(format!("--lcm-url={url}"))
        .arg(&path)
        .status()
        .expect("lcm-logplayer");
    assert!(status.success());
    assert!(wait_until(Duration::from_secs(5), || got.lock().unwrap().len() >= sent.len()));
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    handler.join().unwrap();
    assert_eq!(*got.lock().unwrap(), sent);
}
