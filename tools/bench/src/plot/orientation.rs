//! The orientation benchmark's figures for one trajectory (the paper's Figs. 6–8): reference
//! and reproductions per quaternion component, the log-quaternion error, the angular velocity,
//! and the reproductions' angular acceleration.
//!
//! ```no_run
//! use cdsp_bench::orientation_bench::{bench_one, BenchConfig};
//! let cfg = BenchConfig { n: 1, ..BenchConfig::default() };
//! let demo = &cdsp_bench::synthetic::generate(&cfg.synthetic()).unwrap()[0];
//! let run = bench_one(demo, &cfg, &mut || 0.0).unwrap();
//! cdsp_bench::plot::orientation_figures(std::path::Path::new("figs"), demo, &run).unwrap();
//! ```

use super::plot_err;
use crate::error::Result;
use crate::orientation_bench::TrajectoryRun;
use learner::orientation_demo::{OrientationDemo, OrientationTrajectory};
use learner::quat::Quat;
use nalgebra::Vector3;
use std::path::Path;

type Series<'a> = (&'a str, Vec<(f64, f64)>, plotters::style::RGBColor, bool);

fn line_plot(path: &Path, title: &str, ylabel: &str, panels: &[(String, Vec<Series<'_>>)]) -> Result<()> {
    use plotters::prelude::*;
    let h = 260 * panels.len() as u32;
    let root = SVGBackend::new(path, (900, h)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let root = root.titled(title, ("sans-serif", 20)).map_err(|e| plot_err(path, e))?;
    let areas = root.split_evenly((panels.len(), 1));
    for (area, (name, series)) in areas.iter().zip(panels) {
        let (mut x0, mut x1, mut y0, mut y1) =
            (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for (_, pts, _, _) in series {
            for &(x, y) in pts {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
        let pad = ((y1 - y0) * 0.05).max(1e-9);
        let mut chart = ChartBuilder::on(area)
            .margin(8)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .caption(name, ("sans-serif", 14))
            .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))
            .map_err(|e| plot_err(path, e))?;
        chart.configure_mesh().x_desc("t (s)").y_desc(ylabel).draw().map_err(|e| plot_err(path, e))?;
        for (label, pts, color, dashed) in series {
            let style = color.stroke_width(if *dashed { 1 } else { 2 });
            if *dashed {
                chart
                    .draw_series(DashedLineSeries::new(pts.iter().copied(), 6, 4, style))
                    .map_err(|e| plot_err(path, e))?
                    .label(*label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            } else {
                chart
                    .draw_series(LineSeries::new(pts.iter().copied(), style))
                    .map_err(|e| plot_err(path, e))?
                    .label(*label)
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
            }
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(|e| plot_err(path, e))?;
    }
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(())
}

/// Figs. 6–8 of the paper for one trajectory (quaternion components, log error, angular
/// velocity) plus the angular acceleration of both reproductions (smoothness), as
/// `fig6_quaternion.svg`, `fig7_log_error.svg`, `fig8_angular_velocity.svg` and
/// `fig8b_angular_acceleration.svg` in `dir`.
pub fn orientation_figures(dir: &Path, demo: &OrientationDemo, run: &TrajectoryRun) -> Result<()> {
    use plotters::style::RGBColor;
    let black = RGBColor(0, 0, 0);
    let blue = RGBColor(31, 90, 200);
    let red = RGBColor(210, 40, 40);
    let t = &demo.times;
    let comp = |qs: &[Quat], i: usize| -> Vec<(f64, f64)> {
        t.iter().zip(qs).map(|(t, q)| (*t, q.to_array()[i])).collect()
    };
    let names = ["q_w", "q_x", "q_y", "q_z"];
    let panels: Vec<(String, Vec<Series<'_>>)> = (0..4)
        .map(|i| {
            (
                names[i].to_string(),
                vec![
                    ("reference", comp(&demo.q, i), black, true),
                    ("CDSP", comp(&run.cdsp_rollout.q, i), blue, false),
                    ("ODMP", comp(&run.odmp_rollout.q, i), red, false),
                ],
            )
        })
        .collect();
    line_plot(
        &dir.join("fig6_quaternion.svg"),
        "Reference quaternion and reproductions (Fig. 6)",
        "",
        &panels,
    )?;
    let err = |rep: &OrientationTrajectory| -> Vec<(f64, f64)> {
        t.iter()
            .zip(demo.q.iter().zip(&rep.q))
            .map(|(t, (q, r))| (*t, (*q * r.conj()).log().norm()))
            .collect()
    };
    line_plot(
        &dir.join("fig7_log_error.svg"),
        "Log quaternion error ‖log(q ⊗ q̂*)‖ (Fig. 7)",
        "rad",
        &[(
            "".into(),
            vec![("CDSP", err(&run.cdsp_rollout), blue, false), ("ODMP", err(&run.odmp_rollout), red, false)],
        )],
    )?;
    let wc = |ws: &[Vector3<f64>], i: usize| -> Vec<(f64, f64)> {
        t.iter().zip(ws).map(|(t, w)| (*t, w[i])).collect()
    };
    let axes = ["ω_x", "ω_y", "ω_z"];
    let panels: Vec<(String, Vec<Series<'_>>)> = (0..3)
        .map(|i| {
            (
                axes[i].to_string(),
                vec![
                    ("reference", wc(&demo.omega, i), black, true),
                    ("CDSP", wc(&run.cdsp_rollout.omega, i), blue, false),
                    ("ODMP", wc(&run.odmp_rollout.omega, i), red, false),
                ],
            )
        })
        .collect();
    line_plot(&dir.join("fig8_angular_velocity.svg"), "Angular velocity (Fig. 8)", "rad/s", &panels)?;
    let acc = |rep: &OrientationTrajectory| -> Vec<(f64, f64)> {
        (0..rep.omega.len().saturating_sub(1))
            .map(|i| (t[i], ((rep.omega[i + 1] - rep.omega[i]) / (t[i + 1] - t[i])).norm()))
            .collect()
    };
    line_plot(
        &dir.join("fig8b_angular_acceleration.svg"),
        "Reproduced angular acceleration ‖ω̇‖ (smoothness)",
        "rad/s²",
        &[(
            "".into(),
            vec![("CDSP", acc(&run.cdsp_rollout), blue, false), ("ODMP", acc(&run.odmp_rollout), red, false)],
        )],
    )?;
    Ok(())
}
