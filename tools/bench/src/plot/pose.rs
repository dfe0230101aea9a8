//! The lab's figures per task (the paper's Figs. 10 and 11): demonstrations against
//! reproductions of the learned pose model in 3-D, and their quaternion components over time.
//!
//! ```no_run
//! # fn f(demos: &[learner::pose::PoseDemo], model: &learner::pose::PoseModel) {
//! let pairs: Vec<_> = demos
//!     .iter()
//!     .map(|d| (d.clone(), model.rollout(&d.poses[0], &model.goal(), 0.01, 5.0)))
//!     .collect();
//! cdsp_bench::plot::pose_3d(std::path::Path::new("task_3d.svg"), "task", &pairs).unwrap();
//! cdsp_bench::plot::pose_quaternions(std::path::Path::new("task_q.svg"), "task", &pairs).unwrap();
//! # }
//! ```

use super::plot_err;
use crate::error::Result;
use learner::pose::{PoseDemo, PoseSample};
use plotters::prelude::*;
use std::path::Path;

/// A demonstration and the model's reproduction from its start.
pub type DemoAndRollout = (PoseDemo, Vec<PoseSample>);

/// Positions of the demonstrations (red) and reproductions (blue) in the base frame, 3-D.
pub fn pose_3d(path: &Path, task: &str, pairs: &[DemoAndRollout]) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| plot_err(path, e);
    let root = SVGBackend::new(path, (900, 750)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let all = pairs
        .iter()
        .flat_map(|(d, r)| d.poses.iter().map(|p| p.position).chain(r.iter().map(|s| s.position)));
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in all {
        for i in 0..3 {
            lo[i] = lo[i].min(p[i]);
            hi[i] = hi[i].max(p[i]);
        }
    }
    let pad = |i: usize| 0.05 * (hi[i] - lo[i]).max(1e-3);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{task}: demonstrations (red) and reproductions (blue), base frame [m]"),
            ("sans-serif", 20),
        )
        .margin(20)
        .build_cartesian_3d(
            (lo[0] - pad(0))..(hi[0] + pad(0)),
            (lo[2] - pad(2))..(hi[2] + pad(2)),
            (lo[1] - pad(1))..(hi[1] + pad(1)),
        )
        .map_err(|e| err(&e))?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.7;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart.configure_axes().draw().map_err(|e| err(&e))?;
    for (d, r) in pairs {
        chart
            .draw_series(LineSeries::new(
                d.poses.iter().map(|p| (p.position[0], p.position[2], p.position[1])),
                RED.mix(0.8).stroke_width(2),
            ))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(LineSeries::new(
                r.iter().map(|s| (s.position[0], s.position[2], s.position[1])),
                BLUE.stroke_width(2),
            ))
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// Quaternion components of the demonstrations (red) and reproductions (blue) over time.
pub fn pose_quaternions(path: &Path, task: &str, pairs: &[DemoAndRollout]) -> Result<()> {
    let err = |e: &dyn std::fmt::Display| plot_err(path, e);
    let root = SVGBackend::new(path, (1000, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let areas = root.split_evenly((4, 1));
    let names = ["q_w", "q_x", "q_y", "q_z"];
    let tmax = pairs.iter().map(|(_, r)| r.last().map_or(0.0, |s| s.t)).fold(1.0, f64::max);
    for (c, area) in areas.iter().enumerate() {
        let mut chart = ChartBuilder::on(area)
            .caption(
                if c == 0 {
                    format!("{task}: quaternion components, demonstrations (red) and reproductions (blue)")
                } else {
                    String::new()
                },
                ("sans-serif", 16),
            )
            .margin(8)
            .x_label_area_size(25)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..tmax, -1.05..1.05)
            .map_err(|e| err(&e))?;
        chart.configure_mesh().y_desc(names[c]).x_desc("t [s]").draw().map_err(|e| err(&e))?;
        for (d, r) in pairs {
            // Put the reproduction on the demonstration's hemisphere for display.
            let sign = if d.poses[0].orientation.dot(&r[0].orientation) < 0.0 { -1.0 } else { 1.0 };
            chart
                .draw_series(LineSeries::new(
                    d.times.iter().zip(&d.poses).map(|(t, p)| (*t, p.orientation.to_array()[c])),
                    RED.mix(0.7),
                ))
                .map_err(|e| err(&e))?;
            chart
                .draw_series(LineSeries::new(
                    r.iter().map(|s| (s.t, sign * s.orientation.to_array()[c])),
                    BLUE.stroke_width(2),
                ))
                .map_err(|e| err(&e))?;
        }
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
