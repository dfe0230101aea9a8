use super::*;
use lcmtypes::cdsp::SimClock;
use lcmtypes::LcmMessage;
use rand::Rng;

const ECHO: Channel<SimClock> = Channel::new("ECHO");

/// Publishes a random number on every tick and echoes inputs with the time.
struct Ticker;
impl Node for Ticker {
    type Input = Typed<SimClock>;
    fn name(&self) -> &str {
        "ticker"
    }
    fn subscriptions(&self) -> Vec<String> {
        vec!["IN".into()]
    }
    fn timers(&self) -> Vec<(TimerId, i64)> {
        vec![(1, 10_000), (2, 25_000)]
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, m: Typed<SimClock>) -> Result<(), NodeError> {
        match m.msg.tick {
            0 => return Err(NodeError::rejected("tick", "zero ticks are refused")),
            -1 => panic!("boom"),
            // An encode failure: the count disagrees with the arrays.
            -2 => return ctx.publish(&ECHO, &SimClock { num_channels: 3, ..SimClock::new(0, 0) }),
            _ => {}
        }
        let t = ctx.now();
        ctx.publish(&ECHO, &SimClock::new(t, m.msg.tick))
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, id: TimerId) -> Result<(), NodeError> {
        let r: u32 = ctx.rng().gen();
        ctx.publish_raw(&format!("T{id}"), r.to_le_bytes().to_vec());
        Ok(())
    }
}

fn tick(n: i64) -> Vec<u8> {
    SimClock::new(0, n).encode().unwrap()
}

#[test]
fn timers_have_absolute_phase_and_fire_in_order() {
    let mut h = NodeHost::new(Ticker, 1);
    let out = h.advance_to(55_000);
    // Start at 55 ms: T1 at 60, T2 at 75 not yet; nothing fired at start.
    assert!(out.is_empty());
    let out = h.advance_to(80_000);
    let chans: Vec<_> = out.iter().map(|o| (o.channel.as_str(), o.utime)).collect();
    assert_eq!(chans, vec![("T1", 60_000), ("T1", 70_000), ("T2", 75_000), ("T1", 80_000)]);
}

#[test]
fn same_seed_same_outputs() {
    let run = |seed| {
        let mut h = NodeHost::new(Ticker, seed);
        let mut all = h.advance_to(0);
        all.extend(h.deliver(12_345, "IN", &tick(4)));
        all.extend(h.advance_to(100_000));
        all
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5), run(6));
}

#[test]
fn heartbeats_carry_counters_and_undecodable_counts() {
    let mut h = NodeHost::new(Ticker, 1).with_heartbeat(1_000_000);
    h.deliver(1, "IN", &tick(3));
    h.deliver(2, "IN", b"not lcm");
    let out = h.advance_to(1_000_000);
    let hb: Vec<_> = out.iter().filter(|o| o.channel == "HEARTBEAT_TICKER").collect();
    assert_eq!(hb.len(), 1);
    let m = lcmtypes::cdsp::Heartbeat::decode(&hb[0].data).unwrap();
    assert_eq!((m.node.as_str(), m.received, m.sequence, m.utime), ("ticker", 2, 0, 1_000_000));
    assert_eq!(m.errors, 1);
    assert!(m.status.starts_with("1 undecodable; last error: IN: cannot decode"), "{}", m.status);
}

#[test]
fn errors_panics_and_encode_failures_are_counted_not_fatal() {
    let mut h = NodeHost::new(Ticker, 1);
    // Times 1..5 µs: no timer is due yet (first deadlines 10 ms and 25 ms).
    assert!(h.deliver(1, "IN", &tick(0)).is_empty());
    assert!(h.deliver(2, "IN", &tick(-1)).is_empty());
    assert!(h.deliver(3, "IN", b"").is_empty());
    assert!(h.deliver(4, "IN", &tick(-2)).is_empty(), "a message that does not encode is not published");
    assert!(h.last_error().unwrap().starts_with("ECHO: cannot encode the cdsp.sim_clock_t"));
    let out = h.deliver(5, "IN", &tick(9));
    assert_eq!(out.len(), 1);
    let s = h.stats();
    assert_eq!((s.received, s.errors, s.undecodable, s.panics, s.published), (5, 2, 1, 1, 1));
}

/// A node with a configuration and a file to persist in `dir`.
struct Saver {
    dir: std::path::PathBuf,
}
impl Node for Saver {
    type Input = Typed<SimClock>;
    fn name(&self) -> &str {
        "saver"
    }
    fn subscriptions(&self) -> Vec<String> {
        vec!["IN".into()]
    }
    fn config(&self) -> Option<serde_json::Value> {
        Some(serde_json::json!({"dir": self.dir}))
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, m: Typed<SimClock>) -> Result<(), NodeError> {
        ctx.persist(self.dir.join(format!("{}.bin", m.msg.tick)), vec![1, 2])?;
        ctx.publish(&ECHO, &m.msg)
    }
}

#[test]
fn the_configuration_is_published_once_at_start() {
    let mut h = NodeHost::new(Saver { dir: "/data/x".into() }, 42).with_heartbeat(500_000);
    let out = h.advance_to(7);
    assert_eq!(out.len(), 1);
    assert_eq!(out[0].channel, "CONFIG_SAVER");
    let c = lcmtypes::cdsp::NodeConfig::decode(&out[0].data).unwrap();
    assert_eq!((c.node.as_str(), c.seed, c.heartbeat_us, c.utime), ("saver", 42, 500_000, 7));
    assert_eq!(serde_json::from_str::<serde_json::Value>(&c.settings).unwrap()["dir"], "/data/x");
    assert!(h.advance_to(100).is_empty());
}

#[test]
fn files_are_written_before_the_announcement_recorded_in_a_replay_and_failures_are_errors() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("out");
    let mut disk = NodeHost::new(Saver { dir: dir.clone() }, 1);
    let out = disk.deliver(10, "IN", &tick(3));
    assert_eq!(out.iter().filter(|o| o.channel == "ECHO").count(), 1);
    assert_eq!(std::fs::read(dir.join("3.bin")).unwrap(), vec![1, 2]);

    let replay_dir = tmp.path().join("replayed");
    let mut rec = NodeHost::new(Saver { dir: replay_dir.clone() }, 1)
        .with_persistence(persist::Persistence::Record(Vec::new()));
    let out = rec.deliver(10, "IN", &tick(3));
    assert_eq!(out.iter().filter(|o| o.channel == "ECHO").count(), 1);
    assert_eq!(rec.persisted().len(), 1);
    assert_eq!(rec.persisted()[0].path, replay_dir.join("3.bin"));
    assert!(!replay_dir.exists(), "a replayed node touches no disk");

    // A directory below a regular file cannot be created, not even by root.
    let blocked = tmp.path().join("file");
    std::fs::write(&blocked, b"x").unwrap();
    let mut failing = NodeHost::new(Saver { dir: blocked.join("sub") }, 1);
    let out = failing.deliver(10, "IN", &tick(3));
    assert!(!out.iter().any(|o| o.channel == "ECHO"), "nothing announced after a failed write");
    assert_eq!(failing.stats().errors, 1);
    assert!(failing.last_error().unwrap().contains("not persisted"));
}
