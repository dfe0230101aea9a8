//! The LASA benchmark without the CLI (same library call as `cdsp bench lasa`), for
//! development and when the `cdsp` binary is not buildable:
//! `cargo run --release -p cdsp-bench --example lasa_eval -- [--k N] [--gamma G] [--refine none|paper|traj|grad] [--warp LAYERS] [--bumps N] [--iters N] [--em-restarts N] [--shapes A,B] [--out DIR] [--no-plots]`
use cdsp_bench::{lasa, lasa_bench};
use learner::position::{Refine, TrainOptions};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut o = TrainOptions::default();
    let mut shapes: Vec<String> = lasa::SHAPES.iter().map(|s| s.to_string()).collect();
    let mut out = std::path::PathBuf::from("bench-out/lasa");
    let mut plots = true;
    let mut i = 0;
    while i < args.len() {
        let v = args.get(i + 1).cloned().unwrap_or_default();
        match args[i].as_str() {
            "--k" => o.k = v.parse().expect("--k N"),
            "--gamma" => o.gamma = v.parse().expect("--gamma G"),
            "--warp" => o.warp_layers = v.parse().expect("--warp LAYERS"),
            "--iters" => o.gradient_iterations = v.parse().expect("--iters N"),
            "--em-restarts" => o.em_restarts = v.parse().expect("--em-restarts N"),
            "--bumps" => o.warp_bumps = v.parse().expect("--bumps N"),
            "--refine" => {
                o.refine = match v.as_str() {
                    "none" => Refine::None,
                    "paper" => Refine::Paper,
                    "traj" | "trajectory" => Refine::Trajectory,
                    _ => Refine::Gradient,
                }
            }
            "--shapes" => shapes = v.split(',').map(String::from).collect(),
            "--out" => out = v.into(),
            "--no-plots" => {
                plots = false;
                i += 1;
                continue;
            }
            a => panic!("unknown argument {a}"),
        }
        i += 2;
    }
    let dir = lasa::ensure_lasa(&lasa::data_dir()).expect("LASA data");
    let (_, _, md) = lasa_bench::run_benchmark(&dir, &shapes, &o, &out, plots, &mut |i, n| {
        eprintln!("[{}/{}] {n}", i + 1, shapes.len())
    })
    .expect("benchmark");
    print!("{md}");
}
