//! `cdsp bench ik`: the TRAC-IK protocol on both Baxter arms plus a tracking run and a stream run
//! (time per command while following pose streams: tracking IK with a global fallback, as the
//! driver did, against the `robot::Follower`).
//!
//! The protocol itself is `robot::bench::run_ik_benchmark` (pure, clock injected); this module
//! supplies the clock, the progress bar and the output files:
//! `DIR/ik.json` (`{"global": {n, solve_rate, mean_ms, median_ms, p99_ms, …}, "tracking": {…},
//! "stream_tracking": {commands, reach_rate, median_us, …}, "stream_follow": {…}, …}`)
//! and `DIR/ik.md` (the figures beside TRAC-IK's and KDL's published ones).
//!
//! ```text
//! cdsp bench ik --n 10000 --seed 1 --out out/bench
//! ```

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use robot::bench::{run_ik_benchmark, IkBenchConfig, IkBenchReport, IkStats, StreamStats};
use robot::{Baxter, Clock};

#[derive(clap::Args)]
pub struct IkArgs {
    /// Random targets per arm.
    #[arg(long, default_value_t = 10_000)]
    n: usize,
    /// Seed of the target generator.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Output directory for ik.json and ik.md.
    #[arg(long, default_value = "out/bench")]
    out: PathBuf,
    /// Restart budget per global target (ms).
    #[arg(long, default_value_t = 5.0)]
    budget_ms: f64,
    /// Clock for timings and budgets: `wall` (as TRAC-IK reports) or `cpu` (this thread's CPU
    /// time: not inflated when other jobs share the cores).
    #[arg(long, default_value = "wall", value_parser = ["wall", "cpu"])]
    clock: String,
}

struct WallClock(Instant);
impl Clock for WallClock {
    fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

struct ThreadCpuClock;
impl Clock for ThreadCpuClock {
    fn now_ns(&self) -> u64 {
        let mut ts = libc_timespec::default();
        // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
        unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
    }
}

// A two-function binding instead of a libc dependency for the CLI.
#[repr(C)]
#[derive(Default)]
#[allow(non_camel_case_types)]
struct libc_timespec {
    tv_sec: i64,
    tv_nsec: i64,
}
const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
extern "C" {
    fn clock_gettime(clk: i32, ts: *mut libc_timespec) -> i32;
}

fn stats_json(s: &IkStats) -> serde_json::Value {
    serde_json::json!({
        "n": s.n,
        "solved": s.solved,
        "solve_rate": s.solve_rate,
        "mean_ms": s.mean_ms,
        "median_ms": s.median_ms,
        "p99_ms": s.p99_ms,
        "mean_attempts": s.mean_attempts,
    })
}

fn stream_json(s: &StreamStats) -> serde_json::Value {
    serde_json::json!({
        "commands": s.commands,
        "reached": s.reached,
        "reach_rate": s.reach_rate,
        "mean_us": s.mean_us,
        "median_us": s.median_us,
        "p99_us": s.p99_us,
        "max_step_rad": s.max_step_rad,
        "max_pos_err_m": s.max_pos_err_m,
        "max_rot_err_rad": s.max_rot_err_rad,
    })
}

fn markdown(r: &IkBenchReport, clock: &str, command: &str) -> String {
    let mut md = String::new();
    let _ = writeln!(md, "# IK benchmark (Baxter, TRAC-IK protocol)\n");
    let _ = writeln!(md, "Command: `{command}`\n");
    let _ = writeln!(
        md,
        "{} random joint configurations per arm (both arms) within the limits, their FK poses as targets, \
         tolerance {:e} m and {:e} rad, first seed at mid-range, random restarts up to {} ms per target; \
         timings on the `{clock}` clock, failures included in the times.\n",
        r.config.n,
        r.config.tol_position,
        r.config.tol_rotation,
        r.config.budget_ns as f64 * 1e-6
    );
    let _ = writeln!(md, "| solver | solve rate | mean time | median | p99 |");
    let _ = writeln!(md, "|---|---|---|---|---|");
    let row = |md: &mut String, name: &str, s: &IkStats| {
        let _ = writeln!(
            md,
            "| {name} | {:.2} % ({}/{}) | {:.4} ms | {:.4} ms | {:.4} ms |",
            100.0 * s.solve_rate,
            s.solved,
            s.n,
            s.mean_ms,
            s.median_ms,
            s.p99_ms
        );
    };
    row(&mut md, "**this crate, global** (both arms)", &r.global);
    for (arm, a) in &r.per_arm {
        row(&mut md, &format!("this crate, global, {arm} arm"), &a.global);
    }
    let _ = writeln!(md, "| TRAC-IK (published) | 99.62 % | 0.43 ms | – | – |");
    let _ = writeln!(md, "| KDL with random restarts (published) | 89.62 % | 1.02 ms | – | – |");
    let _ = writeln!(md, "| KDL Newton–Raphson, joint limits (published) | 61.07 % | 2.21 ms | – | – |");
    let _ = writeln!(md);
    let _ = writeln!(
        md,
        "Tracking run (seed = the true configuration perturbed uniformly by up to ±{} rad per joint; target: ≥ 99.9 %, median < 50 µs):\n",
        r.config.tracking_perturbation
    );
    let _ = writeln!(md, "| run | solve rate | mean time | median | p99 |");
    let _ = writeln!(md, "|---|---|---|---|---|");
    row(&mut md, "**tracking** (both arms)", &r.tracking);
    for (arm, a) in &r.per_arm {
        row(&mut md, &format!("tracking, {arm} arm"), &a.tracking);
    }
    let _ = writeln!(
        md,
        "\nStream run (time per command while following): {} streams of {} commands per arm, each the FK \
         poses of a straight joint path (every joint moving up to ±{} rad per {} s command), tolerance \
         1e-8 m / 1e-8 rad, limit margin 0.02 rad; a command counts as reached when FK confirms it:\n",
        r.config.n / r.config.stream_steps,
        r.config.stream_steps,
        r.config.stream_joint_step,
        r.config.stream_dt
    );
    let _ = writeln!(
        md,
        "| per command | reached | mean | median | p99 | largest joint step | largest residual |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|");
    let srow = |md: &mut String, name: &str, s: &StreamStats| {
        let _ = writeln!(
            md,
            "| {name} | {:.2} % ({}/{}) | {:.2} µs | {:.2} µs | {:.2} µs | {:.4} rad | {:.2e} m / {:.2e} rad |",
            100.0 * s.reach_rate,
            s.reached,
            s.commands,
            s.mean_us,
            s.median_us,
            s.p99_us,
            s.max_step_rad,
            s.max_pos_err_m,
            s.max_rot_err_rad
        );
    };
    srow(&mut md, "tracking IK + global fallback (the driver before)", &r.stream_tracking);
    srow(&mut md, "**follower** (`robot::Follower`)", &r.stream_follow);
    for (arm, a) in &r.per_arm {
        srow(&mut md, &format!("tracking IK + global fallback, {arm} arm"), &a.stream_tracking);
        srow(&mut md, &format!("follower, {arm} arm"), &a.stream_follow);
    }
    let _ = writeln!(md, "\nThe published figures were measured by their authors on their own machine.");
    md
}

pub fn run(a: IkArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.n > 0, "--n must be at least 1");
    anyhow::ensure!(
        a.budget_ms.is_finite() && a.budget_ms > 0.0,
        "--budget-ms must be a positive number of milliseconds"
    );
    let baxter = Baxter::new().context("loading the shipped Baxter URDF")?;
    let cfg = IkBenchConfig {
        n: a.n,
        seed: a.seed,
        budget_ns: (a.budget_ms * 1e6) as u64,
        ..IkBenchConfig::default()
    };
    let pb = indicatif::ProgressBar::new((4 * a.n) as u64);
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "IK bench {bar:40} {pos}/{len} solves ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut progress = |done: usize, total: usize| {
        if done % 256 == 0 {
            pb.set_length(total as u64);
            pb.set_position(done as u64);
        }
    };
    let wall = WallClock(Instant::now());
    let report = match a.clock.as_str() {
        "cpu" => run_ik_benchmark(&baxter, &cfg, &ThreadCpuClock, &mut progress)?,
        _ => run_ik_benchmark(&baxter, &cfg, &wall, &mut progress)?,
    };
    pb.finish_and_clear();

    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let mut per_arm = serde_json::Map::new();
    for (arm, s) in &report.per_arm {
        per_arm.insert(
            arm.to_string(),
            serde_json::json!({
                "global": stats_json(&s.global),
                "tracking": stats_json(&s.tracking),
                "stream_tracking": stream_json(&s.stream_tracking),
                "stream_follow": stream_json(&s.stream_follow),
            }),
        );
    }
    let json = serde_json::json!({
        "global": stats_json(&report.global),
        "tracking": stats_json(&report.tracking),
        "stream_tracking": stream_json(&report.stream_tracking),
        "stream_follow": stream_json(&report.stream_follow),
        "per_arm": per_arm,
        "config": {
            "n_per_arm": cfg.n, "seed": cfg.seed, "budget_ms": a.budget_ms, "clock": a.clock,
            "tracking_perturbation_rad": cfg.tracking_perturbation,
            "tol_position_m": cfg.tol_position, "tol_rotation_rad": cfg.tol_rotation,
            "stream_steps": cfg.stream_steps, "stream_dt_s": cfg.stream_dt,
            "stream_joint_step_rad": cfg.stream_joint_step,
        },
        "published": {
            "trac_ik": {"solve_rate": 0.9962, "mean_ms": 0.43},
            "kdl_restarts": {"solve_rate": 0.8962, "mean_ms": 1.02},
            "kdl": {"solve_rate": 0.6107, "mean_ms": 2.21},
        },
    });
    let json_path = a.out.join("ik.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;
    let command = format!(
        "cdsp bench ik --n {} --seed {} --budget-ms {} --clock {}",
        a.n, a.seed, a.budget_ms, a.clock
    );
    let md_path = a.out.join("ik.md");
    std::fs::write(&md_path, markdown(&report, &a.clock, &command))
        .with_context(|| format!("writing {}", md_path.display()))?;
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "global: {:.2} % solved, mean {:.4} ms, median {:.4} ms, p99 {:.4} ms | tracking: {:.2} % solved, median {:.4} ms",
        100.0 * report.global.solve_rate,
        report.global.mean_ms,
        report.global.median_ms,
        report.global.p99_ms,
        100.0 * report.tracking.solve_rate,
        report.tracking.median_ms
    )?;
    writeln!(
        out,
        "per command along streams: tracking IK + global fallback {:.2} % reached, median {:.2} µs, largest step {:.4} rad | follower {:.2} % reached, median {:.2} µs, largest step {:.4} rad",
        100.0 * report.stream_tracking.reach_rate,
        report.stream_tracking.median_us,
        report.stream_tracking.max_step_rad,
        100.0 * report.stream_follow.reach_rate,
        report.stream_follow.median_us,
        report.stream_follow.max_step_rad
    )?;
    writeln!(out, "wrote {} and {}", json_path.display(), md_path.display())?;
    Ok(())
}
