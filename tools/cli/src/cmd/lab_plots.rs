//! Plots of a lab session, per task: demonstrations against reproductions of the learned model
//! in 3-D (the paper's Fig. 10) and quaternion components over time (Fig. 11).

use anyhow::Context as _;
use learner::pose::{Pose, PoseModel};
use learner::quat::Quat;
use plotters::prelude::*;
use std::path::Path;

/// Writes `PLOTS/<task>_3d.svg` and `PLOTS/<task>_quaternion.svg` for every task that has a
/// model in `models` (`<task>.json`) and demonstrations in `demos` (`<task>/demo_<id>.json`).
pub fn plot_all(plots: &Path, models: &Path, demos: &Path, tasks: &[String]) -> anyhow::Result<()> {
    std::fs::create_dir_all(plots)?;
    for task in tasks {
        let model_path = models.join(format!("{task}.json"));
        if !model_path.exists() {
            continue;
        }
        let model =
            PoseModel::load(&model_path).with_context(|| format!("loading {}", model_path.display()))?;
        let demos = nodes::lab::demo_logger::load_all(demos, task)?;
        let goal = model.goal();
        let mut pairs = Vec::new();
        for d in &demos {
            let start = Pose { position: d.position[0], orientation: Quat::from_array(d.orientation[0]) };
            let dur = d.t.last().copied().unwrap_or(1.0) * 1.5;
            let rep = model.rollout(&start, &goal, 0.01, dur);
            pairs.push((d, rep));
        }
        plot_3d(&plots.join(format!("{task}_3d.svg")), task, &pairs)?;
        plot_quat(&plots.join(format!("{task}_quaternion.svg")), task, &pairs)?;
    }
    Ok(())
}

type Pair<'a> = (&'a lcmtypes::cdsp::Demonstration, Vec<learner::pose::PoseSample>);

fn plot_3d(path: &Path, task: &str, pairs: &[Pair<'_>]) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (900, 750)).into_drawing_area();
    root.fill(&WHITE)?;
    let all = pairs.iter().flat_map(|(d, r)| d.position.iter().copied().chain(r.iter().map(|s| s.position)));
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
        )?;
    chart.with_projection(|mut p| {
        p.pitch = 0.5;
        p.yaw = 0.7;
        p.scale = 0.85;
        p.into_matrix()
    });
    chart.configure_axes().draw()?;
    for (d, r) in pairs {
        chart.draw_series(LineSeries::new(
            d.position.iter().map(|p| (p[0], p[2], p[1])),
            RED.mix(0.8).stroke_width(2),
        ))?;
        chart.draw_series(LineSeries::new(
            r.iter().map(|s| (s.position[0], s.position[2], s.position[1])),
            BLUE.stroke_width(2),
        ))?;
    }
    root.present()?;
    Ok(())
}

fn plot_quat(path: &Path, task: &str, pairs: &[Pair<'_>]) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (1000, 800)).into_drawing_area();
    root.fill(&WHITE)?;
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
            .build_cartesian_2d(0.0..tmax, -1.05..1.05)?;
        chart.configure_mesh().y_desc(names[c]).x_desc("t [s]").draw()?;
        for (d, r) in pairs {
            // Put the reproduction on the demonstration's hemisphere for display.
            let sign =
                if Quat::from_array(d.orientation[0]).dot(&r[0].orientation) < 0.0 { -1.0 } else { 1.0 };
            chart.draw_series(LineSeries::new(
                d.t.iter().zip(&d.orientation).map(|(t, q)| (*t, q[c])),
                RED.mix(0.7),
            ))?;
            chart.draw_series(LineSeries::new(
                r.iter().map(|s| (s.t, sign * s.orientation.to_array()[c])),
                BLUE.stroke_width(2),
            ))?;
        }
    }
    root.present()?;
    Ok(())
}
