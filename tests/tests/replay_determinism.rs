//! Determinism contract of the runtime: a node run live over udpm and recorded (A), then
//! replayed from A, publishes the same messages byte for byte, twice in a row. Port: 7811.

use integration_tests::udpm_url;
use lcmtypes::{cdsp, LcmMessage};
use nodes::lcm::eventlog::EventLog;
use nodes::lcm::Lcm;
use nodes::runtime::live::{run_live, LiveOptions};
use nodes::runtime::replay::{replay_log, ReplayMode};
use nodes::runtime::{Channel, Context, Node, Outgoing, TimerId, Typed};
use nodes::NodeError;
use rand::Rng;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

const DET_OUT: Channel<cdsp::SimClock> = Channel::new("DET_OUT");
const DET_HB: Channel<cdsp::Heartbeat> = Channel::new("DET_HB");

/// Filters incoming ticks with state, answers each with its clock, and on a timer publishes a
/// heartbeat carrying a random number: outputs depend on input order, timing, the RNG and timers.
struct Smoother {
    acc: i64,
    seq: i64,
    received: i64,
}

impl Node for Smoother {
    type Input = Typed<cdsp::SimClock>;
    fn name(&self) -> &str {
        "smoother"
    }
    fn subscriptions(&self) -> Vec<String> {
        vec!["DET_IN".into()]
    }
    fn timers(&self) -> Vec<(TimerId, i64)> {
        vec![(0, 20_000)]
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, m: Typed<cdsp::SimClock>) -> Result<(), NodeError> {
        self.received += 1;
        self.acc = (self.acc * 7 + m.msg.tick) % 1_000_003;
        ctx.publish(&DET_OUT, &cdsp::SimClock::new(ctx.now(), self.acc))
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
        self.seq += 1;
        let hb = cdsp::Heartbeat {
            utime: ctx.now(),
            node: "smoother".into(),
            state: cdsp::Heartbeat::RUNNING,
            status: format!("r={}", ctx.rng().gen::<u32>()),
            sequence: self.seq,
            received: self.received,
            published: 0,
            errors: 0,
        };
        ctx.publish(&DET_HB, &hb)
    }
}

fn read_outputs(path: &std::path::Path) -> Vec<Outgoing> {
    EventLog::open(path)
        .unwrap()
        .read_all()
        .unwrap()
        .into_iter()
        .map(|e| Outgoing { utime: e.timestamp, channel: e.channel, data: e.data })
        .collect()
}

#[test]
fn live_record_then_replay_is_byte_identical_twice() {
    let url = udpm_url(7811);
    let dir = tempfile::tempdir().unwrap();
    let inputs = dir.path().join("inputs.lcmlog");
    let outputs = dir.path().join("outputs.lcmlog");
    let opts = LiveOptions {
        url: url.clone(),
        seed: 99,
        run_for: Some(Duration::from_millis(600)),
        record_inputs: Some(inputs.clone()),
        record_outputs: Some(outputs.clone()),
        ..LiveOptions::default()
    };
    let publisher = std::thread::spawn(move || {
        let lcm = Lcm::new(&url).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        for i in 0..40 {
            lcm.publish("DET_IN", &cdsp::SimClock::new(0, i).encode().unwrap()).unwrap();
            // Malformed input too: the node must reject it and keep going.
            if i == 20 {
                lcm.publish("DET_IN", b"not an lcm message").unwrap();
            }
            std::thread::sleep(Duration::from_millis(7));
        }
    });
    let stats =
        run_live(Smoother { acc: 1, seq: 0, received: 0 }, &opts, Arc::new(AtomicBool::new(false))).unwrap();
    publisher.join().unwrap();
    assert_eq!(stats.received, 41, "all 40 ticks and the malformed message were delivered");
    assert_eq!((stats.errors, stats.undecodable), (0, 1));

    let live = read_outputs(&outputs);
    assert!(live.iter().filter(|o| o.channel == "DET_OUT").count() == 40);
    assert!(live.iter().filter(|o| o.channel == "DET_HB").count() >= 20, "timers ran for ~600 ms");
    for _ in 0..2 {
        let run =
            replay_log(Smoother { acc: 1, seq: 0, received: 0 }, &inputs, 99, ReplayMode::Live).unwrap();
        assert_eq!(run.outputs, live, "replay must publish exactly what the live run published");
        assert_eq!(run.stats.undecodable, 1);
        assert!(run.persisted.is_empty());
    }
    // A different seed changes the heartbeats: the comparison above can fail.
    let other = replay_log(Smoother { acc: 1, seq: 0, received: 0 }, &inputs, 100, ReplayMode::Live).unwrap();
    assert_ne!(other.outputs, live);
}
