//! The LASA benchmark as pure functions: train one shape, evaluate SEA / Vrms / DTW exactly as
//! `DESIGN.md` defines them, and summarise. The `cdsp bench lasa` command is a thin shell
//! around [`run_shape`] and [`summarise`] (it adds timing, progress, files and plots).
//!
//! ```no_run
//! use cdsp_bench::{lasa, lasa_bench};
//! use learner::position::TrainOptions;
//! let dir = lasa::ensure_lasa(&lasa::data_dir()).unwrap();
//! let r = lasa_bench::run_shape(&dir, "Angle", &TrainOptions::default()).unwrap();
//! println!("{} SEA {:.1} mm²", r.result.name, r.result.sea_mm2);
//! ```

use crate::error::{BenchError, Result};
use crate::lasa;
use learner::demo::{preprocess, DemoSet};
use learner::metrics;
use learner::position::{self, Certificate, PositionModel, TrainOptions, VelocityField};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Metrics of one shape (the `lasa.json` entry, minus timing which the caller measures).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ShapeResult {
    /// Shape name (`.mat` file name).
    pub name: String,
    /// Number of Gaussians.
    pub k: usize,
    /// Wall-clock training time, filled in by the caller.
    pub train_seconds: f64,
    /// Mean SEA over the demos (mm²).
    pub sea_mm2: f64,
    /// Standard deviation of SEA over the demos.
    pub sea_std_mm2: f64,
    /// Mean Vrms over the demos (mm/s).
    pub vrms: f64,
    /// Mean DTW distance over the demos (mm).
    pub dtw: f64,
    /// The certificate held.
    pub certificate_ok: bool,
    /// Far starts that reached the goal.
    pub far_starts_converged: usize,
    /// Far starts tried.
    pub far_starts_total: usize,
}

/// Everything [`run_shape`] produces.
#[derive(Clone, Debug)]
pub struct ShapeRun {
    /// The metrics.
    pub result: ShapeResult,
    /// The preprocessed demos.
    pub demos: DemoSet,
    /// The trained model.
    pub model: PositionModel,
    /// Its certificate.
    pub certificate: Certificate,
    /// Reproduction of each demo (every integration step).
    pub repros: Vec<Vec<Vec<f64>>>,
    /// Per-demo SEA.
    pub sea_per_demo: Vec<f64>,
}

/// Metrics of any velocity field on a demo set.
pub fn evaluate(f: &dyn VelocityField, set: &DemoSet) -> (Vec<f64>, f64, f64, Vec<Vec<Vec<f64>>>) {
    let field = |x: &[f64], o: &mut [f64]| f.velocity_into(x, o);
    let mut seas = Vec::new();
    let mut vr = 0.0;
    let mut dt = 0.0;
    let mut repros = Vec::new();
    for dm in &set.demos {
        let (r, s) = metrics::sea_for_demo(&field, &dm.x, &set.goal, dm.dt());
        seas.push(s);
        vr += metrics::vrms(&field, &dm.x, &dm.xd);
        dt += metrics::dtw(&r.path, &dm.x);
        repros.push(r.path);
    }
    let n = set.demos.len() as f64;
    (seas, vr / n, dt / n, repros)
}

/// Load, train and evaluate one shape.
pub fn run_shape(dir: &Path, name: &str, opts: &TrainOptions) -> Result<ShapeRun> {
    let shape = lasa::load_shape(dir, name)?;
    let set = preprocess(shape.demos)?;
    let rep = position::train(&set, opts)?;
    let (seas, vrms, dtw, repros) = evaluate(&rep.model, &set);
    let mean = seas.iter().sum::<f64>() / seas.len() as f64;
    let std = (seas.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / seas.len() as f64).sqrt();
    Ok(ShapeRun {
        result: ShapeResult {
            name: name.into(),
            k: rep.model.k(),
            train_seconds: 0.0,
            sea_mm2: mean,
            sea_std_mm2: std,
            vrms,
            dtw,
            certificate_ok: rep.certificate.ok,
            far_starts_converged: rep.certificate.far_starts_converged,
            far_starts_total: rep.certificate.far_starts_total,
        },
        demos: set,
        model: rep.model,
        certificate: rep.certificate,
        repros,
        sea_per_demo: seas,
    })
}

/// The `summary` block of `lasa.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Summary {
    /// Mean over shapes of the per-shape mean SEA.
    pub mean_sea_mm2: f64,
    /// Median over shapes.
    pub median_sea_mm2: f64,
    /// Mean over shapes of Vrms.
    pub mean_vrms: f64,
    /// Median training time per shape.
    pub median_train_seconds: f64,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Summarise shape results.
pub fn summarise(rs: &[ShapeResult]) -> Summary {
    let n = rs.len().max(1) as f64;
    Summary {
        mean_sea_mm2: rs.iter().map(|r| r.sea_mm2).sum::<f64>() / n,
        median_sea_mm2: median(&mut rs.iter().map(|r| r.sea_mm2).collect::<Vec<_>>()),
        mean_vrms: rs.iter().map(|r| r.vrms).sum::<f64>() / n,
        median_train_seconds: median(&mut rs.iter().map(|r| r.train_seconds).collect::<Vec<_>>()),
    }
}

/// Run the whole benchmark and write its files into `out`: `lasa.json`, `lasa.md`,
/// `<shape>/repro_<i>.csv` (every integration step, header `x,y`), `<shape>/model.json`, and
/// `<shape>.svg` unless `plots` is false. `progress(i, name)` is called before each shape.
/// Training time is measured with the wall clock here (the only place in the crate), around
/// `position::train` alone; it is reported, never used in a computation.
pub fn run_benchmark(
    data: &Path,
    shapes: &[String],
    opts: &TrainOptions,
    out: &Path,
    plots: bool,
    progress: &mut dyn FnMut(usize, &str),
) -> Result<(Vec<ShapeResult>, Summary, String)> {
    use std::io::Write;
    let ioe = BenchError::io;
    std::fs::create_dir_all(out).map_err(|e| ioe(out, e))?;
    let mut results = Vec::new();
    for (i, name) in shapes.iter().enumerate() {
        progress(i, name);
        let shape = lasa::load_shape(data, name)?;
        let set = preprocess(shape.demos)?;
        let t0 = std::time::Instant::now();
        let rep = position::train(&set, opts)?;
        let train_seconds = t0.elapsed().as_secs_f64();
        let (seas, vrms, dtw, repros) = evaluate(&rep.model, &set);
        let mean = seas.iter().sum::<f64>() / seas.len() as f64;
        let std = (seas.iter().map(|s| (s - mean).powi(2)).sum::<f64>() / seas.len() as f64).sqrt();
        let dir = out.join(name);
        std::fs::create_dir_all(&dir).map_err(|e| ioe(&dir, e))?;
        for (j, r) in repros.iter().enumerate() {
            let p = dir.join(format!("repro_{j}.csv"));
            let mut s = String::from("x,y\n");
            for q in r {
                s += &format!("{},{}\n", q[0], q[1]);
            }
            std::fs::File::create(&p).and_then(|mut f| f.write_all(s.as_bytes())).map_err(|e| ioe(&p, e))?;
        }
        position::save(&dir.join("model.json"), &rep.model, &rep.certificate)?;
        if plots {
            crate::plot::streamlines_svg(&out.join(format!("{name}.svg")), name, &rep.model, &set, &repros)?;
        }
        results.push(ShapeResult {
            name: name.clone(),
            k: rep.model.k(),
            train_seconds,
            sea_mm2: mean,
            sea_std_mm2: std,
            vrms,
            dtw,
            certificate_ok: rep.certificate.ok,
            far_starts_converged: rep.certificate.far_starts_converged,
            far_starts_total: rep.certificate.far_starts_total,
        });
    }
    let summary = summarise(&results);
    let json = serde_json::json!({
        "metric": "SEA per DESIGN.md: RK4 rollout from each demo start at the demo dt until |x-x*|<1e-3 or 3x the demo length in steps; reproduction resampled by arc length to the demo's number of points; sum over t of the shoelace area of (xh(t), xh(t+1), x(t+1), x(t)); mean over the shape's demos; LASA units as mm, so mm^2",
        "shapes": results,
        "summary": summary,
    });
    let jp = out.join("lasa.json");
    std::fs::write(&jp, serde_json::to_string_pretty(&json).expect("json")).map_err(|e| ioe(&jp, e))?;
    let mut md = String::from(
        "| shape | K | train s | SEA mm² | SEA std | Vrms | DTW | certificate | far starts |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in &results {
        md += &format!(
            "| {} | {} | {:.2} | {:.1} | {:.1} | {:.2} | {:.0} | {} | {}/{} |\n",
            r.name,
            r.k,
            r.train_seconds,
            r.sea_mm2,
            r.sea_std_mm2,
            r.vrms,
            r.dtw,
            if r.certificate_ok { "ok" } else { "FAIL" },
            r.far_starts_converged,
            r.far_starts_total
        );
    }
    md += &format!(
        "\n**mean SEA {:.1} mm², median SEA {:.1} mm², mean Vrms {:.2}, median train {:.3} s**\n",
        summary.mean_sea_mm2, summary.median_sea_mm2, summary.mean_vrms, summary.median_train_seconds
    );
    let mp = out.join("lasa.md");
    std::fs::write(&mp, &md).map_err(|e| ioe(&mp, e))?;
    Ok((results, summary, md))
}
