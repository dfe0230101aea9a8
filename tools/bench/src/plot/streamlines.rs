//! SVG plots of 2-D position dynamics as in the paper's Figs. 1, 3 and 5: streamlines of the
//! learned field (light grey), demonstrations (solid red) and reproductions (dashed blue).
//!
//! ```no_run
//! # fn demo(model: &learner::position::PositionModel, set: &learner::demo::DemoSet) {
//! let repros: Vec<Vec<Vec<f64>>> = vec![];
//! cdsp_bench::plot::streamlines_svg(std::path::Path::new("shape.svg"), "Angle", model, set, &repros)
//!     .unwrap();
//! # }
//! ```

use super::plot_err;
use crate::error::{BenchError, Result};
use learner::demo::DemoSet;
use learner::metrics::rollout;
use learner::position::VelocityField;
use plotters::prelude::*;
use std::path::Path;

/// Write an SVG with streamlines of `field` over the demos' bounding box (plus a margin),
/// the demos and the reproductions. Only 2-D fields are supported.
pub fn streamlines_svg(
    path: &Path,
    title: &str,
    field: &dyn VelocityField,
    set: &DemoSet,
    repros: &[Vec<Vec<f64>>],
) -> Result<()> {
    if field.dim() != 2 {
        return Err(BenchError::Setting {
            setting: "streamline plot dimension",
            value: field.dim().to_string(),
            expected: "a 2-D model",
        });
    }
    let pts = set.demos.iter().flat_map(|d| d.x.iter()).chain(std::iter::once(&set.goal));
    let (mut x0, mut x1, mut y0, mut y1) =
        (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for p in pts {
        x0 = x0.min(p[0]);
        x1 = x1.max(p[0]);
        y0 = y0.min(p[1]);
        y1 = y1.max(p[1]);
    }
    let mx = 0.15 * (x1 - x0).max(y1 - y0).max(1e-9);
    let (x0, x1, y0, y1) = (x0 - mx, x1 + mx, y0 - mx, y1 + mx);
    let root = SVGBackend::new(path, (640, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_err(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| plot_err(path, e))?;
    chart.configure_mesh().disable_mesh().draw().map_err(|e| plot_err(path, e))?;
    // Streamlines: short rollouts from a grid, step scaled to the demos' time scale.
    let dt = set.demos.iter().map(|d| d.dt()).sum::<f64>() / set.demos.len() as f64;
    let f = |x: &[f64], o: &mut [f64]| field.velocity_into(x, o);
    let grey = RGBColor(190, 190, 190);
    let n = 18;
    for i in 0..n {
        for j in 0..n {
            let s =
                [x0 + (x1 - x0) * (i as f64 + 0.5) / n as f64, y0 + (y1 - y0) * (j as f64 + 0.5) / n as f64];
            let r = rollout(&f, &s, &set.goal, dt, 400, 1e-3 * mx);
            // every 8th state keeps the SVG small; the lines stay smooth at plot resolution
            let line: Vec<(f64, f64)> = r
                .path
                .iter()
                .step_by(8)
                .filter(|p| p[0] >= x0 && p[0] <= x1 && p[1] >= y0 && p[1] <= y1)
                .map(|p| (p[0], p[1]))
                .collect();
            chart.draw_series(LineSeries::new(line, grey.stroke_width(1))).map_err(|e| plot_err(path, e))?;
        }
    }
    for d in &set.demos {
        let line: Vec<(f64, f64)> = d.x.iter().step_by(4).chain(d.x.last()).map(|p| (p[0], p[1])).collect();
        chart.draw_series(LineSeries::new(line, RED.stroke_width(2))).map_err(|e| plot_err(path, e))?;
    }
    for r in repros {
        // dashed: draw every other short segment
        let pts: Vec<(f64, f64)> = r.iter().step_by(4).chain(r.last()).map(|p| (p[0], p[1])).collect();
        let seg = (pts.len() / 60).max(2);
        for (c, chunk) in pts.chunks(seg).enumerate() {
            if c % 2 == 0 {
                chart
                    .draw_series(LineSeries::new(chunk.to_vec(), BLUE.stroke_width(2)))
                    .map_err(|e| plot_err(path, e))?;
            }
        }
    }
    chart
        .draw_series(std::iter::once(Circle::new((set.goal[0], set.goal[1]), 5, BLACK.filled())))
        .map_err(|e| plot_err(path, e))?;
    root.present().map_err(|e| plot_err(path, e))?;
    Ok(())
}
