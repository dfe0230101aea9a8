//! `cdsp train` and `cdsp rollout`: learn a certified CDSP position model from CSV demos
//! (`t,x,y[,z]`), and roll a saved model out from a start point.

use anyhow::Context;
use learner::position::{self, TrainOptions, VelocityField};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// CSV demonstrations with columns t,x,y[,z] (one file per demo).
    #[arg(long, num_args = 1.., required = true)]
    demos: Vec<PathBuf>,
    /// Output model file (JSON).
    #[arg(long)]
    out: PathBuf,
    /// Number of Gaussians; 0 = automatic.
    #[arg(long, default_value_t = 0)]
    k: usize,
    /// Contraction rate in units of 1 / (mean demo duration).
    #[arg(long, default_value_t = 0.25)]
    gamma: f64,
    /// Random seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(clap::Args)]
pub struct RolloutArgs {
    /// Model file written by `cdsp train`.
    #[arg(long)]
    model: PathBuf,
    /// Start point, comma-separated (x,y or x,y,z).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    start: Vec<f64>,
    /// Integration step (s).
    #[arg(long, default_value_t = 0.01)]
    dt: f64,
    /// Maximum number of steps.
    #[arg(long, default_value_t = 100_000)]
    max_steps: usize,
    /// Stop within this distance of the goal.
    #[arg(long, default_value_t = 1e-3)]
    tol: f64,
}

pub fn run_train(a: TrainArgs) -> anyhow::Result<()> {
    let raw = a.demos.iter().map(|p| learner::demo::read_csv(p)).collect::<Result<Vec<_>, _>>()?;
    let set = learner::demo::preprocess(raw)?;
    for w in &set.warnings {
        eprintln!("warning: {w}");
    }
    let opts = TrainOptions { k: a.k, gamma: a.gamma, seed: a.seed, ..TrainOptions::default() };
    let rep = position::train(&set, &opts).context("training failed")?;
    position::save(&a.out, &rep.model, &rep.certificate)?;
    let c = &rep.certificate;
    eprintln!(
        "model {}: K = {}, Eq. 23 cost {:.4} (EM init {:.4}), LMI max eig {:.2e}, min eig M_p {:.3}, far starts {}/{}",
        a.out.display(),
        rep.model.k(),
        rep.cost_final,
        rep.cost_em,
        c.lmi_max_eig.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        c.m_p_min_eig,
        c.far_starts_converged,
        c.far_starts_total
    );
    Ok(())
}

pub fn run_rollout(a: RolloutArgs) -> anyhow::Result<()> {
    // The arguments first: a bad step is refused before any file is read.
    anyhow::ensure!(a.dt.is_finite() && a.dt > 0.0, "--dt {}: must be a finite number of seconds > 0", a.dt);
    anyhow::ensure!(a.tol.is_finite() && a.tol >= 0.0, "--tol {}: must be a finite distance >= 0", a.tol);
    let (model, _) = position::load(&a.model)?;
    anyhow::ensure!(
        a.start.len() == model.dim(),
        "--start has {} coordinates but the model is {}-dimensional",
        a.start.len(),
        model.dim()
    );
    anyhow::ensure!(a.start.iter().all(|v| v.is_finite()), "--start must be finite");
    let f = |x: &[f64], o: &mut [f64]| model.velocity_into(x, o);
    let r = learner::metrics::rollout(&f, &a.start, &model.goal, a.dt, a.max_steps, a.tol);
    let cols: Vec<&str> = ["x", "y", "z"].iter().take(model.dim()).copied().collect();
    println!("t,{}", cols.join(","));
    for (i, p) in r.path.iter().enumerate() {
        let v: Vec<String> = p.iter().map(|x| x.to_string()).collect();
        println!("{},{}", i as f64 * a.dt, v.join(","));
    }
    if !r.converged {
        eprintln!("warning: did not reach the goal within {} steps", a.max_steps);
    }
    Ok(())
}
