//! SVG figures: streamlines of 2-D position fields with demonstrations and reproductions
//! (the paper's Figs. 1, 3 and 5), the orientation benchmark's Figs. 6–8, and the lab's
//! Figs. 10–11 (pose demonstrations against reproductions). Plotting errors become
//! [`BenchError::Plot`] naming the file.
//!
//! ```no_run
//! # fn f(model: &learner::position::PositionModel, set: &learner::demo::DemoSet) {
//! cdsp_bench::plot::streamlines_svg(std::path::Path::new("Angle.svg"), "Angle", model, set, &[])
//!     .unwrap();
//! # }
//! ```

mod orientation;
mod pose;
mod streamlines;

pub use orientation::orientation_figures;
pub use pose::{pose_3d, pose_quaternions, DemoAndRollout};
pub use streamlines::streamlines_svg;

use crate::error::BenchError;
use std::path::Path;

/// A plotting library error while drawing `path`.
fn plot_err(path: &Path, e: impl std::fmt::Display) -> BenchError {
    BenchError::Plot { path: path.to_path_buf(), what: e.to_string() }
}
