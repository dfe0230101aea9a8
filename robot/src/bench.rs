//! The IK benchmark (TRAC-IK's protocol) as a pure function: the caller injects the clock.
//!
//! Global run, per arm: `n` random joint configurations uniform within the limits, their FK
//! poses as targets, tolerance 1e-5 m / 1e-5 rad, the first seed at the middle of the ranges,
//! random restarts until the per-target budget (5 ms) is spent. Tracking run: the same targets,
//! seeded with the true configuration perturbed by up to ±0.1 rad per joint. Every reported
//! success is re-checked with an independent FK evaluation.
//!
//! Stream run (time per command while following): per arm, `n / stream_steps` pose streams, each
//! the FK poses of a straight joint-space path of `stream_steps` commands at `stream_dt` (start
//! uniform within the limits less 0.1 rad, every joint moving by up to ±`stream_joint_step` per
//! command). Each stream is followed twice, alternately: by tracking IK seeded from its previous
//! solution with global IK when it fails (the driver's per-command path before the follower) and
//! by the [`Follower`](crate::Follower), both to the driver's tolerance 1e-8 m / 1e-8 rad with a
//! 0.02 rad limit margin.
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
use crate::budget::{AttemptBudget, Clock, ClockBudget};
use crate::error::RobotError;
use crate::follow::{FollowOptions, FollowOutcome, Follower};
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
    /// Stream run: commands per stream.
    pub stream_steps: usize,
    /// Stream run: command period (s).
    pub stream_dt: f64,
    /// Stream run: largest joint motion per command (rad).
    pub stream_joint_step: f64,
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
            stream_steps: 20,
            stream_dt: 0.01,
            stream_joint_step: 0.01,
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

/// Per-command figures of following pose streams.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StreamStats {
    /// Commands followed.
    pub commands: usize,
    /// Commands whose answer reaches its target to the tolerance (re-checked by FK).
    pub reached: usize,
    /// Fraction reached, 0..1.
    pub reach_rate: f64,
    /// Time per command (µs).
    pub mean_us: f64,
    pub median_us: f64,
    pub p99_us: f64,
    /// Largest joint motion of one command over all streams (rad).
    pub max_step_rad: f64,
    /// Largest remaining position error of a command (m).
    pub max_pos_err_m: f64,
    /// Largest remaining rotation error of a command (rad).
    pub max_rot_err_rad: f64,
}

impl StreamStats {
    fn from_acc(acc: &mut StreamAcc) -> Self {
        let t = IkStats::from_samples(&mut acc.times, acc.reached, 0);
        StreamStats {
            commands: t.n,
            reached: acc.reached,
            reach_rate: t.solve_rate,
            mean_us: t.mean_ms * 1e3,
            median_us: t.median_ms * 1e3,
            p99_us: t.p99_ms * 1e3,
            max_step_rad: acc.max_step,
            max_pos_err_m: acc.max_pos_err,
            max_rot_err_rad: acc.max_rot_err,
        }
    }
}

#[derive(Default, Clone)]
struct StreamAcc {
    times: Vec<u64>,
    reached: usize,
    max_step: f64,
    max_pos_err: f64,
    max_rot_err: f64,
}

impl StreamAcc {
    fn absorb(&mut self, other: &StreamAcc) {
        self.times.extend_from_slice(&other.times);
        self.reached += other.reached;
        self.max_step = self.max_step.max(other.max_step);
        self.max_pos_err = self.max_pos_err.max(other.max_pos_err);
        self.max_rot_err = self.max_rot_err.max(other.max_rot_err);
    }

    /// Books one command's answer `q` (from `from`) for `target`.
    fn record(
        &mut self,
        model: &crate::model::ArmModel,
        from: &JointVector,
        q: &JointVector,
        target: &IkTarget,
        claimed: bool,
    ) -> Result<(), RobotError> {
        let IkTarget::Pose(goal) = target else { return Ok(()) };
        let (dp, dr) = model.fk(q)?.distance(goal);
        if claimed
            && dp <= STREAM_TOL * (1.0 + 1e-6)
            && dr <= STREAM_TOL * (1.0 + 1e-3)
            && model.within_limits(q, 0.0)
        {
            self.reached += 1;
        }
        self.max_step = self.max_step.max(max_abs_diff(q, from));
        self.max_pos_err = self.max_pos_err.max(dp);
        self.max_rot_err = self.max_rot_err.max(dr);
        Ok(())
    }
}

/// Every run, over both arms and per arm.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IkBenchReport {
    pub config: IkBenchConfig,
    pub global: IkStats,
    pub tracking: IkStats,
    /// Streams followed by tracking IK with a global fallback (the driver's path before the
    /// follower).
    pub stream_tracking: StreamStats,
    /// The same streams followed by the [`Follower`].
    pub stream_follow: StreamStats,
    pub per_arm: BTreeMap<Arm, ArmStats>,
}

/// One arm's figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ArmStats {
    pub global: IkStats,
    pub tracking: IkStats,
    pub stream_tracking: StreamStats,
    pub stream_follow: StreamStats,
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
    for (name, v) in [("stream_dt", cfg.stream_dt), ("stream_joint_step", cfg.stream_joint_step)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(RobotError::InvalidParameter {
                name: name.into(),
                value: v,
                reason: "must be a positive number".into(),
            });
        }
    }
    if cfg.stream_steps == 0 {
        return Err(RobotError::InvalidParameter {
            name: "stream_steps".into(),
            value: 0.0,
            reason: "must be at least 1".into(),
        });
    }
    let opts =
        IkOptions { tol_position: cfg.tol_position, tol_rotation: cfg.tol_rotation, ..IkOptions::default() };
    let streams = cfg.n / cfg.stream_steps;
    let total = (2 * cfg.n + 2 * streams * cfg.stream_steps) * Arm::BOTH.len();
    let mut done = 0;
    let mut per_arm = BTreeMap::new();
    let (mut g_all, mut t_all) = (Acc::default(), Acc::default());
    let (mut st_all, mut sf_all) = (StreamAcc::default(), StreamAcc::default());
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
        let (mut st, mut sf) = (StreamAcc::default(), StreamAcc::default());
        let mut stream_rng = ChaCha8Rng::seed_from_u64(
            cfg.seed.wrapping_mul(0xD1B5_4A32_D192_ED03).wrapping_add(arm_index as u64),
        );
        for _ in 0..streams {
            let (q0, path) = stream(model, cfg, &mut stream_rng)?;
            follow_by_tracking(model, &q0, &path, clock, &mut st)?;
            follow_by_follower(model, cfg, &q0, &path, clock, &mut sf)?;
            done += 2 * path.len();
            progress(done, total);
        }
        st_all.absorb(&st);
        sf_all.absorb(&sf);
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
                stream_tracking: StreamStats::from_acc(&mut st),
                stream_follow: StreamStats::from_acc(&mut sf),
            },
        );
    }
    Ok(IkBenchReport {
        config: cfg.clone(),
        global: IkStats::from_samples(&mut g_all.times, g_all.solved, g_all.attempts),
        tracking: IkStats::from_samples(&mut t_all.times, t_all.solved, t_all.attempts),
        stream_tracking: StreamStats::from_acc(&mut st_all),
        stream_follow: StreamStats::from_acc(&mut sf_all),
        per_arm,
    })
}

/// The driver's tolerances and limit margin, used by both stream runs.
const STREAM_TOL: f64 = 1e-8;
const STREAM_MARGIN: f64 = 0.02;

/// One stream: its start angles and the FK poses of a straight joint-space path from them.
fn stream(
    model: &crate::model::ArmModel,
    cfg: &IkBenchConfig,
    rng: &mut ChaCha8Rng,
) -> Result<(JointVector, Vec<IkTarget>), RobotError> {
    let (lo, hi) = (model.lower(), model.upper());
    let q0: JointVector = std::array::from_fn(|i| rng.gen_range(lo[i] + 0.1..=hi[i] - 0.1));
    let w = cfg.stream_joint_step;
    let dq: JointVector = std::array::from_fn(|_| rng.gen_range(-w..=w));
    let mut path = Vec::with_capacity(cfg.stream_steps);
    for k in 1..=cfg.stream_steps {
        let q: JointVector =
            std::array::from_fn(|i| (q0[i] + dq[i] * k as f64).clamp(lo[i] + 0.05, hi[i] - 0.05));
        path.push(IkTarget::Pose(model.fk(&q)?));
    }
    Ok((q0, path))
}

fn max_abs_diff(a: &JointVector, b: &JointVector) -> f64 {
    a.iter().zip(b).fold(0.0f64, |m, (x, y)| m.max((x - y).abs()))
}

/// The driver's per-command path before the follower: tracking IK from the previous solution,
/// global IK (40 attempts, the closest of 8 extra solutions) when it fails.
fn follow_by_tracking(
    model: &crate::model::ArmModel,
    q0: &JointVector,
    path: &[IkTarget],
    clock: &dyn Clock,
    acc: &mut StreamAcc,
) -> Result<(), RobotError> {
    let io = IkOptions {
        limit_margin: STREAM_MARGIN,
        tol_position: STREAM_TOL,
        tol_rotation: STREAM_TOL,
        ..IkOptions::default()
    };
    let global = IkOptions { extra_attempts: 8, ..io.clone() };
    let mut q = *q0;
    for target in path {
        let t0 = clock.now_ns();
        let r = model
            .ik_tracking(target, &q, &io)
            .or_else(|_| model.ik_global(target, Some(&q), &mut AttemptBudget::new(40), &global));
        acc.times.push(clock.now_ns().saturating_sub(t0));
        let (next, claimed) = match r {
            Ok(s) => (s.q, true),
            Err(RobotError::Unreachable { best_q, .. }) => (best_q, false),
            Err(e) => return Err(e),
        };
        acc.record(model, &q, &next, target, claimed)?;
        q = next;
    }
    Ok(())
}

/// The same stream through the follower.
fn follow_by_follower(
    model: &crate::model::ArmModel,
    cfg: &IkBenchConfig,
    q0: &JointVector,
    path: &[IkTarget],
    clock: &dyn Clock,
    acc: &mut StreamAcc,
) -> Result<(), RobotError> {
    let opts = FollowOptions {
        limit_margin: STREAM_MARGIN,
        tol_position: STREAM_TOL,
        tol_rotation: STREAM_TOL,
        ..FollowOptions::default()
    };
    let mut follower = Follower::new(model.clone(), opts)?;
    let mut q = *q0;
    for target in path {
        let t0 = clock.now_ns();
        let s = follower.follow(&q, target, cfg.stream_dt)?;
        acc.times.push(clock.now_ns().saturating_sub(t0));
        acc.record(model, &q, &s.q, target, s.outcome == FollowOutcome::Reached)?;
        q = s.q;
    }
    Ok(())
}
