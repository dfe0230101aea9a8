//! Calls f(x) of the `position` bench's K = 10 models in a plain loop, for measurements that a
//! loaded machine does not disturb: under cachegrind the instruction count per call is the
//! difference of two runs divided by the difference of their call counts (docs/lasa.md, "Speed of
//! the learned field"). Also prints the time per call and a checksum of f over 400 points, which
//! changes if any value does.
//!
//! `cargo run --release -p cdsp-bench --example field_cost -- 3 warped 1000000`
//! (dimension 2 or 3; `warped` or `plain`; number of calls).
use learner::position::VelocityField;
use std::hint::black_box;

#[path = "../benches/common/mod.rs"]
mod common;

fn main() {
    let usage = "usage: field_cost <2|3> <warped|plain> <calls>";
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(d), Some(kind), Some(n)) = (args.first(), args.get(1), args.get(2)) else {
        eprintln!("{usage}");
        std::process::exit(2);
    };
    let d: usize = match d.parse() {
        Ok(d @ (2 | 3)) => d,
        _ => {
            eprintln!("dimension {d:?}: 2 or 3 ({usage})");
            std::process::exit(2);
        }
    };
    let Ok(n) = n.parse::<usize>() else {
        eprintln!("calls {n:?}: not a count ({usage})");
        std::process::exit(2);
    };
    let m = match kind.as_str() {
        "warped" => common::warped(d, 10),
        "plain" => common::model(d, 10),
        other => {
            eprintln!("model {other:?}: warped or plain ({usage})");
            std::process::exit(2);
        }
    };
    let mut out = vec![0.0; d];
    let mut checksum = 0.0f64;
    for i in 0..400 {
        let x: Vec<f64> = (0..d).map(|j| ((i * 13 + j * 7) as f64 * 0.37).sin() * 5.0).collect();
        m.velocity_into(&x, &mut out);
        checksum += out.iter().sum::<f64>();
    }
    let x = vec![1.5; d];
    let t = std::time::Instant::now();
    for _ in 0..n {
        m.velocity_into(black_box(&x), &mut out);
        black_box(out[0]);
    }
    let ns = t.elapsed().as_nanos() as f64 / n.max(1) as f64;
    println!("d = {d} {kind}: {ns:.1} ns per call over {n} calls; checksum {checksum:.17e}");
}
