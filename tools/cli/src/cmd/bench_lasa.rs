//! `cdsp bench lasa`: train and evaluate CDSP on the LASA handwriting shapes; writes
//! `DIR/lasa.json`, `DIR/lasa.md`, `DIR/<shape>/repro_<i>.csv` and `DIR/<shape>.svg`.
//! The benchmark is `cdsp_bench::lasa_bench`; this is the shell (arguments, progress bar).

use anyhow::Context;
use cdsp_bench::{lasa, lasa_bench};
use learner::position::{Refine, TrainOptions};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct LasaArgs {
    /// Comma-separated shape names (as the .mat files are named); default all 30.
    #[arg(long, value_delimiter = ',')]
    shapes: Option<Vec<String>>,
    /// Number of Gaussians per shape; 0 (default) = automatic choice from {6, 8, 10}.
    #[arg(long, default_value_t = 0)]
    k: usize,
    /// Output folder.
    #[arg(long, default_value = "bench-out/lasa")]
    out: PathBuf,
    /// Skip the SVG plots (faster).
    #[arg(long)]
    no_plots: bool,
    /// What follows the convex step: `paper` (Eq. 23 with the SDP's M_p, the paper-faithful
    /// model), `trajectory` (the candidate metric whose rollouts best follow the demos), or
    /// `gradient` (the default: trajectory, then certified gradient refinement with a warp).
    #[arg(long, default_value = "gradient", value_parser = ["paper", "trajectory", "gradient"])]
    refine: String,
    /// Coupling layers of the warp (`--refine gradient`; 0 = Eq. 8 in the original coordinates).
    #[arg(long, default_value_t = TrainOptions::default().warp_layers)]
    warp: usize,
}

pub fn run(a: LasaArgs) -> anyhow::Result<()> {
    let shapes: Vec<String> = match a.shapes {
        Some(s) => s,
        None => lasa::SHAPES.iter().map(|s| s.to_string()).collect(),
    };
    for s in &shapes {
        lasa::check_shape(s)?;
    }
    let data = lasa::ensure_lasa(&lasa::data_dir())?;
    let refine = match a.refine.as_str() {
        "paper" => Refine::Paper,
        "trajectory" => Refine::Trajectory,
        _ => Refine::Gradient,
    };
    let opts = TrainOptions { k: a.k, refine, warp_layers: a.warp, ..TrainOptions::default() };
    let pb = indicatif::ProgressBar::new(shapes.len() as u64);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} [{elapsed}]")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (_, _, md) = lasa_bench::run_benchmark(&data, &shapes, &opts, &a.out, !a.no_plots, &mut |i, name| {
        pb.set_position(i as u64);
        pb.set_message(name.to_string());
    })
    .with_context(|| format!("LASA benchmark into {}", a.out.display()))?;
    pb.finish_and_clear();
    print!("{md}");
    Ok(())
}
