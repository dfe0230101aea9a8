//! The IK benchmark (TRAC-IK's protocol) as a pure function: the caller injects the clock.
//!
//! Global run, per arm: `n` random joint configurations uniform within the limits, their FK
//! poses as targets, tolerance 1e-5 m / 1e-5 rad, the first seed at the middle of the ranges,
//! random restarts until the per-target budget (5 ms) is spent. Tracking run: the same targets,
//! seeded with the true configuration perturbed by up to ±0.1 rad per joint. Every reported
//! success is re-checked with an independent FK evaluation.
//!
//! ```
//! use robot::{bench::{run_ik_benchmark, IkBenchConfig}, Baxter, Clock};
//! use std::cell::Cell;
//! // A fake clock that advances 1 µs per reading: deterministic, good enough for a smoke run.
//! struct Fake(Cell<u64>);
//! impl Clock for Fake { fn now_ns(&self) -> u64 { let t = self.0.get() + 1000; self.0.set(t); t } }
//! let cfg = IkBenchConfig { n: 20, ..IkBenchConfig::default() };
//! let report = run_ik_benchmark(&Baxter::new().unwrap(), &cfg, &Fake(Cell::new(0)), &mut |_, _| {}).unwrap();
//! assert_eq!(report.global.n, 40);
//! ```

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::arm::Arm;
use crate::budget::{Clock, ClockBudget};
use crate::error::RobotError;
use crate::ik::{IkOptions, IkTarget};
use crate::model::{Baxter, JointVector};

/// Benchmark settings.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IkBenchConfig {
    /// Targets per arm.
    pub n: usize,
    /// Seed of the target generator.
    pub seed: u64,
    /// Restart budget per global target (ns).
    pub budget_ns: u64,
    /// Tracking seeds: true angles perturbed uniformly by up to this (rad).
    pub tracking_perturbation: f64,
    /// Position tolerance (m).
    pub tol_position: f64,
    /// Rotation tolerance (rad).
    pub tol_rotation: f64,
}

impl Default for IkBenchConfig {
    fn default() -> Self {
        IkBenchConfig {
            n: 10_000,
            seed: 1,
            budget_ns: 5_000_000,
            tracking_perturbation: 0.1,
            tol_position: 1e-5,
            tol_rotation: 1e-5,
        }
    }
}

/// Solve statistics of one run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IkStats {
    pub n: usize,
    pub solved: usize,
    /// Fraction solved, 0..1.
    pub solve_rate: f64,
    /// Mean time per target over all targets, failures included (ms).
    pub mean_ms: f64,
    pub median_ms: f64,
    pub p99_ms: f64,
    /// Mean attempts (1 = the first seed worked).
    pub mean_attempts: f64,
}

impl IkStats {
    fn from_samples(times_ns: &mut [u64], solved: usize, attempts: usize) -> Self {
        let n = times_ns.len();
        times_ns.sort_unstable();
        let q = |f: f64| -> f64 {
            if n == 0 {
                return 0.0;
            }
            let idx = ((f * n as f64).ceil() as usize).clamp(1, n) - 1;
            times_ns[idx] as f64 * 1e-6
        };
        let mean =
            if n == 0 { 0.0 } else { times_ns.iter().map(|&t| t as f64).sum::<f64>() / n as f64 * 1e-6 };
        IkStats {
            n,
            solved,
            solve_rate: if n == 0 { 0.0 } else { solved as f64 / n as f64 },
            mean_ms: mean,
            median_ms: q(0.5),
            p99_ms: q(0.99),
            mean_attempts: if n == 0 { 0.0 } else { attempts as f64 / n as f64 },
        }
    }
}

/// Both runs, over both arms and per arm.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IkBenchReport {
    pub config: IkBenchConfig,
    pub global: IkStats,
    pub tracking: IkStats,
    pub per_arm: BTreeMap<Arm, ArmStats>,
}

/// One arm's figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ArmStats {
    pub global: IkStats,
    pub tracking: IkStats,
}

#[derive(Default)]
struct Acc {
    times: Vec<u64>,
    solved: usize,
    attempts: usize,
}

/// Runs the benchmark; `progress(done, total)` is called after every target.
pub fn run_ik_benchmark(
    baxter: &Baxter,
    cfg: &IkBenchConfig,
    clock: &dyn Clock,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<IkBenchReport, RobotError> {
    if !(cfg.tracking_perturbation.is_finite() && cfg.tracking_perturbation >= 0.0) {
        return Err(RobotError::InvalidParameter {
            name: "tracking_perturbation".into(),
            value: cfg.tracking_perturbation,
            reason: "must be finite and >= 0".into(),
        });
    }
    let opts =
        IkOptions { tol_position: cfg.tol_position, tol_rotation: cfg.tol_rotation, ..IkOptions::default() };
    let total = 2 * cfg.n * Arm::BOTH.len();
    let mut done = 0;
    let mut per_arm = BTreeMap::new();
    let (mut g_all, mut t_all) = (Acc::default(), Acc::default());
    for (arm_index, arm) in Arm::BOTH.into_iter().enumerate() {
        let model = baxter.arm(arm);
        let (lo, hi) = (model.lower(), model.upper());
        let mut rng = ChaCha8Rng::seed_from_u64(
            cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(arm_index as u64),
        );
        let (mut g, mut t) = (Acc::default(), Acc::default());
        for k in 0..cfg.n {
            let q_true: JointVector = std::array::from_fn(|i| rng.gen_range(lo[i]..=hi[i]));
            let w = cfg.tracking_perturbation;
            let seed: JointVector = model.clamp(&std::array::from_fn(|i| {
                q_true[i] + if w > 0.0 { rng.gen_range(-w..=w) } else { 0.0 }
            }));
            let goal = model.fk(&q_true)?;
            let target = IkTarget::Pose(goal);
            let check = |q: &JointVector| -> Result<bool, RobotError> {
                let reached = model.fk(q)?;
                let (dp, dr) = reached.distance(&goal);
                Ok(dp <= cfg.tol_position * (1.0 + 1e-9)
                    && dr <= cfg.tol_rotation * (1.0 + 1e-6)
                    && model.within_limits(q, 0.0))
            };
            // Each target gets its own restart stream so a run is reproducible target by target.
            let opts_k =
                IkOptions { rng_seed: cfg.seed ^ ((arm_index as u64) << 40) ^ k as u64, ..opts.clone() };

            let t0 = clock.now_ns();
            let mut budget = ClockBudget::new(clock, cfg.budget_ns);
            let r = model.ik_global(&target, None, &mut budget, &opts_k);
            g.times.push(clock.now_ns().saturating_sub(t0));
            match r {
                Ok(s) => {
                    g.attempts += s.attempts;
                    if check(&s.q)? {
                        g.solved += 1;
                    }
                }
                Err(RobotError::Unreachable { attempts, .. }) => g.attempts += attempts,
                Err(e) => return Err(e),
            }
            done += 1;
            progress(done, total);

            let t0 = clock.now_ns();
            let r = model.ik_tracking(&target, &seed, &opts_k);
            t.times.push(clock.now_ns().saturating_sub(t0));
            match r {
                Ok(s) => {
                    t.attempts += s.attempts;
                    if check(&s.q)? {
                        t.solved += 1;
                    }
                }
                Err(RobotError::Unreachable { attempts, .. }) => t.attempts += attempts,
                Err(e) => return Err(e),
            }
            done += 1;
            progress(done, total);
        }
        g_all.times.extend_from_slice(&g.times);
        g_all.solved += g.solved;
        g_all.attempts += g.attempts;
        t_all.times.extend_from_slice(&t.times);
        t_all.solved += t.solved;
        t_all.attempts += t.attempts;
        per_arm.insert(
            arm,
            ArmStats {
                global: IkStats::from_samples(&mut g.times, g.solved, g.attempts),
                tracking: IkStats::from_samples(&mut t.times, t.solved, t.attempts),
            },
        );
    }
    Ok(IkBenchReport {
        config: cfg.clone(),
        global: IkStats::from_samples(&mut g_all.times, g_all.solved, g_all.attempts),
        tracking: IkStats::from_samples(&mut t_all.times, t_all.solved, t_all.attempts),
        per_arm,
    })
}
