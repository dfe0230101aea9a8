//! `cdsp bench orientation`: the synthetic orientation benchmark of the paper's Sect. 5.2
//! (CDSP vs the orientation DMP). Thin shell over `cdsp_bench::orientation_bench`: argument
//! parsing, wall-clock timing of training, a progress bar and file output.
//!
//! Writes `DIR/orientation.json`, `DIR/orientation.md`, `DIR/dataset/traj_<i>.csv`,
//! `DIR/cdsp/repro_<i>.csv`, `DIR/odmp/repro_<i>.csv`, `DIR/cdsp/certificates.json` and the
//! SVG plots of trajectory 0 (`fig6_quaternion.svg`, `fig7_log_error.svg`,
//! `fig8_angular_velocity.svg`, `fig8b_angular_acceleration.svg`).

use anyhow::Context;
use cdsp_bench::orientation_bench::{bench_one, markdown, summarise, BenchConfig};
use cdsp_bench::plot::orientation_figures;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct OrientationArgs {
    /// Number of synthetic trajectories.
    #[arg(long, default_value_t = 200)]
    pub n: usize,
    /// Gaussians of the CDSP model (the paper uses 9).
    #[arg(long, default_value_t = 9)]
    pub k: usize,
    /// Output directory.
    #[arg(long, default_value = "bench-orientation")]
    pub out: PathBuf,
    /// Data set seed.
    #[arg(long, default_value_t = 5)]
    pub seed: u64,
    /// Gauss-Newton refinement iterations of CDSP on the reproduction error (0 = the paper's
    /// Eq. 44 fit only; every iterate keeps its certificate).
    #[arg(long, default_value_t = 3)]
    pub refine: usize,
}

pub fn run(a: OrientationArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.n >= 1, "--n must be at least 1");
    anyhow::ensure!(a.k >= 1, "--k must be at least 1");
    let mut cfg = BenchConfig { n: a.n, k: a.k, seed: a.seed, ..BenchConfig::default() };
    cfg.cdsp.refine_iterations = a.refine;
    let data =
        cdsp_bench::synthetic::generate(&cfg.synthetic()).context("generating the synthetic data set")?;
    for sub in ["dataset", "cdsp", "odmp"] {
        std::fs::create_dir_all(a.out.join(sub))
            .with_context(|| format!("creating {}", a.out.join(sub).display()))?;
    }
    let bar = indicatif::ProgressBar::new(data.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} ({elapsed}, eta {eta})")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("orientation");
    let start = Instant::now();
    let mut clock = || start.elapsed().as_secs_f64();
    let mut runs = Vec::with_capacity(data.len());
    let mut certificates = Vec::with_capacity(data.len());
    for (i, demo) in data.iter().enumerate() {
        demo.write_csv(&a.out.join("dataset").join(format!("traj_{i}.csv")))?;
        let run = bench_one(demo, &cfg, &mut clock).with_context(|| format!("trajectory {i}"))?;
        run.cdsp_rollout.write_csv(&a.out.join("cdsp").join(format!("repro_{i}.csv")))?;
        run.odmp_rollout.write_csv(&a.out.join("odmp").join(format!("repro_{i}.csv")))?;
        certificates.push(run.model.certificate.clone());
        bar.set_message(format!(
            "cdsp {:.2e} / odmp {:.2e} rad",
            run.cdsp.mean_log_error_rad, run.odmp.mean_log_error_rad
        ));
        runs.push(run);
        bar.inc(1);
    }
    bar.finish();
    let report = summarise(&cfg, &runs);
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(a.out.join("orientation.json"), json + "\n")?;
    std::fs::write(
        a.out.join("cdsp").join("certificates.json"),
        serde_json::to_string_pretty(&certificates)? + "\n",
    )?;
    let command = format!(
        "cdsp bench orientation --n {} --k {} --seed {} --refine {} --out {}",
        a.n,
        a.k,
        a.seed,
        a.refine,
        a.out.display()
    );
    std::fs::write(a.out.join("orientation.md"), markdown(&report, &runs, &command))?;
    orientation_figures(&a.out, &data[0], &runs[0])?;
    println!("{}", markdown(&report, &runs, &command));
    Ok(())
}
