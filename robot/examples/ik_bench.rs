//! The IK benchmark without the CLI: `cargo run --release -p robot --example ik_bench -- [n] [seed]`.
//! Prints the report as JSON. (`cdsp bench ik` runs the same library function.)

use std::time::Instant;

use robot::bench::{run_ik_benchmark, IkBenchConfig};
use robot::{Baxter, Clock};

struct Wall(Instant);
impl Clock for Wall {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n = args.get(1).map(|s| s.parse().expect("n: a count")).unwrap_or(10_000);
    let seed = args.get(2).map(|s| s.parse().expect("seed: an integer")).unwrap_or(1);
    let baxter = Baxter::new().expect("shipped URDF loads");
    let cfg = IkBenchConfig { n, seed, ..IkBenchConfig::default() };
    let report =
        run_ik_benchmark(&baxter, &cfg, &Wall(Instant::now()), &mut |_, _| {}).expect("benchmark runs");
    println!("{}", serde_json::to_string_pretty(&report).expect("serialisable"));
}
