//! The synthetic orientation benchmark of the paper's Sect. 5.2: CDSP against the orientation
//! DMP of Ude et al. (2014), each trained on one trajectory of the [`crate::synthetic`] data
//! set and tested on the same trajectory, as in the paper.
//!
//! The library part is pure: [`bench_one`] trains and evaluates both methods on one demo with
//! an *injected* clock (the CLI passes a wall clock; tests can pass a fake one), [`summarise`]
//! turns per-trajectory results into the report of `DIR/orientation.json`, and
//! [`crate::plot::orientation_figures`] draws the paper's Figs. 6–8 for one trajectory.
//!
//! Metrics (DESIGN.md): the log-quaternion error `‖log(q(t) ⊗ q̂(t)*)‖` (Eq. 27, radians),
//! averaged over the samples of a trajectory; its maximum; the final error (the same at the last
//! sample); `max_norm_deviation = max |‖q̂‖ − 1|` over the reproduction; `converged`: the rollout,
//! continued past the demo's end, reaches the goal (angle < 1e-3 rad) at rest
//! (`‖ω‖ τ < 1e-3`) within 10 durations; `mean_angular_jerk`: the mean of `‖d²ω/dt²‖`
//! (second differences of the reproduced angular velocity at the data's sampling).
//!
//! ```no_run
//! use cdsp_bench::orientation_bench::{bench_one, summarise, BenchConfig};
//! use cdsp_bench::synthetic::generate;
//! let cfg = BenchConfig { n: 2, ..BenchConfig::default() };
//! let data = generate(&cfg.synthetic()).unwrap();
//! let mut t = 0.0;
//! let mut clock = || { t += 1.0; t }; // a fake clock: 1 "second" per call
//! let runs: Vec<_> = data.iter().map(|d| bench_one(d, &cfg, &mut clock).unwrap()).collect();
//! let report = summarise(&cfg, &runs);
//! assert_eq!(report.n, 2);
//! ```

use crate::error::Result;
use crate::odmp::{Odmp, OdmpParams};
use crate::synthetic::SyntheticConfig;
use learner::orientation::{train, OrientationModel, OrientationOptions};
use learner::orientation_demo::{OrientationDemo, OrientationTrajectory};
use learner::quat;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Benchmark settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchConfig {
    /// Number of trajectories.
    pub n: usize,
    /// Gaussians of the CDSP model.
    pub k: usize,
    /// Trajectory duration, s.
    pub duration_s: f64,
    /// Samples per trajectory.
    pub samples: usize,
    /// Data set seed.
    pub seed: u64,
    /// CDSP settings (`k` is overridden by [`BenchConfig::k`]).
    pub cdsp: OrientationOptions,
    /// ODMP settings.
    pub odmp: OdmpParams,
}

impl Default for BenchConfig {
    fn default() -> Self {
        let s = SyntheticConfig::default();
        BenchConfig {
            n: s.n,
            k: 9,
            duration_s: s.duration_s,
            samples: s.samples,
            seed: s.seed,
            cdsp: OrientationOptions::default(),
            odmp: OdmpParams::default(),
        }
    }
}

impl BenchConfig {
    /// The data set these settings describe.
    pub fn synthetic(&self) -> SyntheticConfig {
        SyntheticConfig { n: self.n, duration_s: self.duration_s, samples: self.samples, seed: self.seed }
    }
}

/// One method on one trajectory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodRun {
    /// Mean log-quaternion error over the samples, rad.
    pub mean_log_error_rad: f64,
    /// Largest log-quaternion error, rad.
    pub max_log_error_rad: f64,
    /// Log-quaternion error at the last sample, rad.
    pub final_error_rad: f64,
    /// Largest `|‖q̂‖ − 1|`.
    pub max_norm_deviation: f64,
    /// Reached the goal at rest after the demo's end.
    pub converged: bool,
    /// Training time, s (from the injected clock).
    pub train_seconds: f64,
    /// Mean `‖d²ω/dt²‖`, rad/s³.
    pub angular_jerk: f64,
}

/// Both methods on one trajectory, with the reproductions.
#[derive(Clone, Debug)]
pub struct TrajectoryRun {
    /// CDSP figures.
    pub cdsp: MethodRun,
    /// ODMP figures.
    pub odmp: MethodRun,
    /// CDSP reproduction at the data's times.
    pub cdsp_rollout: OrientationTrajectory,
    /// ODMP reproduction at the data's times.
    pub odmp_rollout: OrientationTrajectory,
    /// The trained CDSP model (with its certificate).
    pub model: OrientationModel,
}

/// Summary of one method over all trajectories (the keys of `orientation.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MethodSummary {
    /// Mean over trajectories of the per-trajectory mean log error, rad.
    pub mean_log_error_rad: f64,
    /// Standard deviation over trajectories of the per-trajectory mean log error, rad.
    pub std_log_error_rad: f64,
    /// Largest log error anywhere, rad.
    pub max_log_error_rad: f64,
    /// Mean final error, rad.
    pub mean_final_error_rad: f64,
    /// Largest `|‖q̂‖ − 1|` anywhere.
    pub max_norm_deviation: f64,
    /// Trajectories whose reproduction converged.
    pub converged: usize,
    /// Mean training time per trajectory, s.
    pub mean_train_seconds: f64,
    /// Mean angular jerk, rad/s³.
    pub mean_angular_jerk: f64,
}

/// The report written to `DIR/orientation.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// Trajectories.
    pub n: usize,
    /// Gaussians of the CDSP model.
    pub k: usize,
    /// Duration of each trajectory, s.
    pub duration_s: f64,
    /// Samples per trajectory.
    pub samples: usize,
    /// `"cdsp"` and `"odmp"`.
    pub methods: BTreeMap<String, MethodSummary>,
}

/// Mean log-quaternion error, its maximum and the final one, between a demo and a rollout.
pub fn log_errors(demo: &OrientationDemo, rep: &OrientationTrajectory) -> (f64, f64, f64) {
    let errs: Vec<f64> = demo.q.iter().zip(&rep.q).map(|(q, r)| (*q * r.conj()).log().norm()).collect();
    let mean = errs.iter().sum::<f64>() / errs.len().max(1) as f64;
    let max = errs.iter().copied().fold(0.0, f64::max);
    (mean, max, *errs.last().unwrap_or(&0.0))
}

/// Mean `‖d²ω/dt²‖` by second differences (uniform sampling assumed, as in the data set).
pub fn angular_jerk(rep: &OrientationTrajectory) -> f64 {
    let n = rep.omega.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for t in 1..n - 1 {
        let dt = 0.5 * (rep.times[t + 1] - rep.times[t - 1]);
        s += ((rep.omega[t + 1] - rep.omega[t] * 2.0 + rep.omega[t - 1]) / (dt * dt)).norm();
    }
    s / (n - 2) as f64
}

fn odmp_converged(dmp: &Odmp, demo: &OrientationDemo, tol: f64) -> (bool, f64) {
    let dt = demo.times[1] - demo.times[0];
    let horizon = 10.0 * demo.duration();
    let steps = (horizon / dt).ceil() as usize;
    let times: Vec<f64> = (0..=steps).map(|i| i as f64 * dt).collect();
    let r = dmp.rollout(&demo.q[0], &demo.omega[0], &times);
    let tau = demo.duration();
    let ok =
        r.q.iter()
            .zip(&r.omega)
            .any(|(q, w)| quat::angle_between(q, &demo.goal()) < tol && w.norm() * tau < tol);
    (ok, r.max_norm_deviation())
}

/// Train and test both methods on one demonstration. `now()` returns seconds from any clock.
pub fn bench_one(
    demo: &OrientationDemo,
    cfg: &BenchConfig,
    now: &mut dyn FnMut() -> f64,
) -> Result<TrajectoryRun> {
    let opts = OrientationOptions { k: cfg.k, ..cfg.cdsp.clone() };
    let q_g = demo.goal();
    let t0 = now();
    let model = train(std::slice::from_ref(demo), &opts)?;
    let t1 = now();
    let dmp = Odmp::train(demo, &cfg.odmp)?;
    let t2 = now();
    let cdsp_rollout = model.rollout(&demo.q[0], &demo.omega[0], &q_g, &demo.times);
    let odmp_rollout = dmp.rollout(&demo.q[0], &demo.omega[0], &demo.times);
    let tol = 1e-3;
    let run = model.run_to_convergence(&demo.q[0], &demo.omega[0], &q_g, 10.0 * demo.duration(), tol);
    let (c_mean, c_max, c_final) = log_errors(demo, &cdsp_rollout);
    let (o_mean, o_max, o_final) = log_errors(demo, &odmp_rollout);
    let (o_conv, o_dev) = odmp_converged(&dmp, demo, tol);
    let cdsp = MethodRun {
        mean_log_error_rad: c_mean,
        max_log_error_rad: c_max,
        final_error_rad: c_final,
        max_norm_deviation: cdsp_rollout.max_norm_deviation().max(run.max_norm_deviation),
        converged: run.converged,
        train_seconds: t1 - t0,
        angular_jerk: angular_jerk(&cdsp_rollout),
    };
    let odmp = MethodRun {
        mean_log_error_rad: o_mean,
        max_log_error_rad: o_max,
        final_error_rad: o_final,
        max_norm_deviation: odmp_rollout.max_norm_deviation().max(o_dev),
        converged: o_conv,
        train_seconds: t2 - t1,
        angular_jerk: angular_jerk(&odmp_rollout),
    };
    Ok(TrajectoryRun { cdsp, odmp, cdsp_rollout, odmp_rollout, model })
}

fn summary(runs: &[&MethodRun]) -> MethodSummary {
    let n = runs.len().max(1) as f64;
    let mean = runs.iter().map(|r| r.mean_log_error_rad).sum::<f64>() / n;
    let var = runs.iter().map(|r| (r.mean_log_error_rad - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    MethodSummary {
        mean_log_error_rad: mean,
        std_log_error_rad: var.sqrt(),
        max_log_error_rad: runs.iter().map(|r| r.max_log_error_rad).fold(0.0, f64::max),
        mean_final_error_rad: runs.iter().map(|r| r.final_error_rad).sum::<f64>() / n,
        max_norm_deviation: runs.iter().map(|r| r.max_norm_deviation).fold(0.0, f64::max),
        converged: runs.iter().filter(|r| r.converged).count(),
        mean_train_seconds: runs.iter().map(|r| r.train_seconds).sum::<f64>() / n,
        mean_angular_jerk: runs.iter().map(|r| r.angular_jerk).sum::<f64>() / n,
    }
}

/// The report over all trajectories.
pub fn summarise(cfg: &BenchConfig, runs: &[TrajectoryRun]) -> BenchReport {
    let mut methods = BTreeMap::new();
    methods.insert("cdsp".to_string(), summary(&runs.iter().map(|r| &r.cdsp).collect::<Vec<_>>()));
    methods.insert("odmp".to_string(), summary(&runs.iter().map(|r| &r.odmp).collect::<Vec<_>>()));
    BenchReport { n: runs.len(), k: cfg.k, duration_s: cfg.duration_s, samples: cfg.samples, methods }
}

/// A Markdown summary of the report (the content of `DIR/orientation.md`).
pub fn markdown(report: &BenchReport, runs: &[TrajectoryRun], command: &str) -> String {
    let c = &report.methods["cdsp"];
    let o = &report.methods["odmp"];
    let certs_ok = runs.iter().filter(|r| r.model.certificate.ok).count();
    let starts: usize = runs.iter().map(|r| r.model.certificate.starts_total).sum();
    let starts_conv: usize = runs.iter().map(|r| r.model.certificate.starts_converged).sum();
    let worst_lmi = runs
        .iter()
        .flat_map(|r| r.model.certificate.lmi_max_eig.iter().copied())
        .fold(f64::NEG_INFINITY, f64::max);
    let max_start = runs.iter().map(|r| r.model.certificate.max_start_angle_deg).fold(0.0, f64::max);
    let mut s = String::new();
    s.push_str("# Synthetic orientation benchmark (paper Sect. 5.2)\n\n");
    s.push_str(&format!("Command: `{command}`\n\n"));
    s.push_str(&format!(
        "{} minimum-jerk trajectories, {} s, {} samples each; CDSP with K = {}; each method trained and tested on the same trajectory.\n\n",
        report.n, report.duration_s, report.samples, report.k
    ));
    s.push_str("| metric | CDSP | ODMP |\n|---|---|---|\n");
    let row = |name: &str, a: String, b: String| format!("| {name} | {a} | {b} |\n");
    s.push_str(&row(
        "mean log error (rad)",
        format!("{:.3e}", c.mean_log_error_rad),
        format!("{:.3e}", o.mean_log_error_rad),
    ));
    s.push_str(&row(
        "std of per-trajectory mean (rad)",
        format!("{:.3e}", c.std_log_error_rad),
        format!("{:.3e}", o.std_log_error_rad),
    ));
    s.push_str(&row(
        "max log error (rad)",
        format!("{:.3e}", c.max_log_error_rad),
        format!("{:.3e}", o.max_log_error_rad),
    ));
    s.push_str(&row(
        "mean final error (rad)",
        format!("{:.3e}", c.mean_final_error_rad),
        format!("{:.3e}", o.mean_final_error_rad),
    ));
    s.push_str(&row(
        "max ‖q‖ deviation",
        format!("{:.2e}", c.max_norm_deviation),
        format!("{:.2e}", o.max_norm_deviation),
    ));
    s.push_str(&row(
        "converged",
        format!("{}/{}", c.converged, report.n),
        format!("{}/{}", o.converged, report.n),
    ));
    s.push_str(&row(
        "mean training time (s)",
        format!("{:.4}", c.mean_train_seconds),
        format!("{:.5}", o.mean_train_seconds),
    ));
    s.push_str(&row(
        "mean angular jerk (rad/s³)",
        format!("{:.3e}", c.mean_angular_jerk),
        format!("{:.3e}", o.mean_angular_jerk),
    ));
    s.push_str(&format!(
        "\nCDSP certificates: {certs_ok}/{} models pass (largest coupled-LMI eigenvalue {worst_lmi:.3e}); \
         {starts_conv}/{starts} random far starts converged (initial errors up to {max_start:.1}°, random initial ω).\n",
        runs.len()
    ));
    let wins = runs.iter().filter(|r| r.cdsp.mean_log_error_rad <= r.odmp.mean_log_error_rad).count();
    s.push_str(&format!("CDSP's mean error is at most ODMP's on {wins}/{} trajectories.\n", runs.len()));
    s.push_str("\nPlots of trajectory 0: `fig6_quaternion.svg`, `fig7_log_error.svg`, `fig8_angular_velocity.svg`, `fig8b_angular_acceleration.svg`.\n");
    s
}
