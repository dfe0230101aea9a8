//! A process for the multi-process lockstep test: `lockstep_peer master URL TICKS FOLLOWER…` runs
//! a toy world that owns the clock; `lockstep_peer follower URL NAME` runs a toy controller that
//! answers the world's state and also talks to the other follower. With `LOCKSTEP_ACK_URL` set,
//! acknowledgements travel on that URL (the separate ack path) instead of the session URL.

use lcmtypes::cdsp;
use nodes::lcm::Lcm;
use nodes::runtime::lockstep::{run_follower_host, run_master_host, AckPath, FollowerHooks, MasterOptions};
use nodes::runtime::{Channel, Context, Node, NodeHost, TimerId, Typed};
use nodes::NodeError;
use rand::Rng;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

const STATE: Channel<cdsp::SimClock> = Channel::new("STATE");
const CMD_A: Channel<cdsp::SimClock> = Channel::new("CMD_A");
const CMD_B: Channel<cdsp::SimClock> = Channel::new("CMD_B");
const PEER_A: Channel<cdsp::SimClock> = Channel::new("PEER_A");
const PEER_B: Channel<cdsp::SimClock> = Channel::new("PEER_B");

struct World {
    x: i64,
}
impl Node for World {
    type Input = Typed<cdsp::SimClock>;
    fn name(&self) -> &str {
        "world"
    }
    fn subscriptions(&self) -> Vec<String> {
        vec!["CMD_A".into(), "CMD_B".into()]
    }
    fn timers(&self) -> Vec<(TimerId, i64)> {
        vec![(0, 10_000)]
    }
    fn on_message(&mut self, _ctx: &mut Context<'_>, m: Typed<cdsp::SimClock>) -> Result<(), NodeError> {
        self.x = (self.x * 31 + m.msg.tick + if m.channel == "CMD_A" { 1 } else { 2 }) % 1_000_000_007;
        Ok(())
    }
    fn on_timer(&mut self, ctx: &mut Context<'_>, _id: TimerId) -> Result<(), NodeError> {
        let t = ctx.now();
        ctx.publish(&STATE, &cdsp::SimClock::new(t, self.x))
    }
}

struct Controller {
    name: String,
    peer_value: i64,
}
impl Node for Controller {
    type Input = Typed<cdsp::SimClock>;
    fn name(&self) -> &str {
        &self.name
    }
    fn subscriptions(&self) -> Vec<String> {
        let other = if self.name == "a" { "PEER_B" } else { "PEER_A" };
        vec!["STATE".into(), other.into()]
    }
    fn on_message(&mut self, ctx: &mut Context<'_>, m: Typed<cdsp::SimClock>) -> Result<(), NodeError> {
        let (ch, m) = (m.channel, m.msg);
        if ch.starts_with("PEER") {
            self.peer_value = m.tick;
            return Ok(());
        }
        let noise: i64 = ctx.rng().gen_range(0..1000);
        let v = m.tick ^ self.peer_value ^ noise;
        let t = ctx.now();
        let (cmd, peer) = if self.name == "a" { (CMD_A, PEER_A) } else { (CMD_B, PEER_B) };
        ctx.publish(&cmd, &cdsp::SimClock::new(t, v))?;
        ctx.publish(&peer, &cdsp::SimClock::new(t, v % 977))
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let lcm = Arc::new(Lcm::new(&args[2]).expect("lcm"));
    let stop = Arc::new(AtomicBool::new(false));
    let acks = match std::env::var("LOCKSTEP_ACK_URL") {
        Ok(u) if !u.is_empty() => AckPath::Separate(Arc::new(Lcm::new(&u).expect("ack lcm"))),
        _ => AckPath::Shared,
    };
    match args[1].as_str() {
        "master" => {
            let ticks: i64 = args[3].parse().unwrap();
            let opts = MasterOptions {
                start_utime: 1_000_000,
                dt: 10_000,
                max_ticks: ticks,
                ack_timeout: Duration::from_secs(10),
                realtime: false,
            };
            run_master_host(NodeHost::new(World { x: 1 }, 7), args[4..].to_vec(), lcm, &acks, &opts, stop)
                .expect("master");
        }
        "follower" => {
            let name = args[3].clone();
            let seed = if name == "a" { 11 } else { 12 };
            let host = NodeHost::new(Controller { name, peer_value: 0 }, seed);
            run_follower_host(host, lcm, &acks, &FollowerHooks::default(), stop).expect("follower");
        }
        other => panic!("unknown role {other}"),
    }
}
