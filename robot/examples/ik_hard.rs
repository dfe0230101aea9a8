//! Diagnostic: attempts needed per global target (TRAC-IK protocol, attempt budget instead of
//! time), to see the tail. `cargo run --release -p robot --example ik_hard -- [n]`
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robot::{Arm, AttemptBudget, Baxter, IkOptions, IkTarget, JointVector, RobotError};

fn main() {
    let n: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(10_000);
    let b = Baxter::new().unwrap();
    let mut hist = std::collections::BTreeMap::new();
    let mut fails = 0;
    let mut total_iters = 0usize;
    for arm in Arm::BOTH {
        let m = b.arm(arm);
        let (lo, hi) = (m.lower(), m.upper());
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        for k in 0..n {
            let q: JointVector = std::array::from_fn(|i| rng.gen_range(lo[i]..=hi[i]));
            let goal = IkTarget::Pose(m.fk(&q).unwrap());
            let opts = IkOptions { rng_seed: k as u64, ..IkOptions::default() };
            match m.ik_global(&goal, None, &mut AttemptBudget::new(2000), &opts) {
                Ok(s) => {
                    total_iters += s.iterations;
                    let bucket = match s.attempts {
                        1 => 1,
                        2..=5 => 5,
                        6..=20 => 20,
                        21..=100 => 100,
                        101..=500 => 500,
                        _ => 2000,
                    };
                    *hist.entry(bucket).or_insert(0) += 1;
                    if s.attempts > 100 {
                        eprintln!("{arm} hard target q={q:?} attempts {}", s.attempts);
                    }
                }
                Err(RobotError::Unreachable { best_pos_err_mm, best_rot_err_deg, .. }) => {
                    fails += 1;
                    eprintln!("{arm} FAIL q={q:?} best {best_pos_err_mm} mm {best_rot_err_deg} deg");
                }
                Err(e) => panic!("{e}"),
            }
        }
    }
    println!(
        "attempts histogram (<= bucket): {hist:?}, fails {fails}, mean iterations {:.1}",
        total_iters as f64 / (2 * n) as f64
    );
}
