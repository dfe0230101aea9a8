//! Benchmarks of the CDSP learner and everything only they need: the data sets, the comparison
//! baseline, the metrics' reports and the plots. The `cdsp bench …` commands and the lab's
//! plots are thin shells over this crate.
//!
//! Why a crate of its own: `learner` is the maths the robot stack runs (the trainer and the pose
//! generator link it), so it depends on maths crates only. Loading the LASA data set needs a
//! zip reader and a MAT-file parser, the figures need a plotting library; none of that belongs
//! in a node. For the same reason the data sets and the baseline live here too:
//! - [`lasa`]: the LASA handwriting shapes (a data set; `learner` only sees its
//!   [`learner::demo::RawDemo`]s);
//! - [`synthetic`]: the synthetic orientation data set of the paper's Sect. 5.2, generated from
//!   a seed (a data set for the benchmark, as linfa keeps its data sets in `linfa-datasets`);
//! - [`odmp`]: the orientation DMP of Ude et al. (2014), the paper's comparison method: a
//!   baseline the benchmark measures CDSP against, never used by the stack.
//!
//! The benchmarks themselves: [`lasa_bench`] (position, `cdsp bench lasa`) and
//! [`orientation_bench`] (orientation, `cdsp bench orientation`); SVG figures in [`plot`].
//! Errors are [`BenchError`]s; a learner error keeps its own type inside
//! ([`BenchError::Learner`]).
//!
//! ```no_run
//! use cdsp_bench::{lasa, lasa_bench};
//! use learner::position::TrainOptions;
//! let dir = lasa::ensure_lasa(&lasa::data_dir()).unwrap();
//! let run = lasa_bench::run_shape(&dir, "Angle", &TrainOptions::default()).unwrap();
//! println!("{}: SEA {:.1} mm²", run.result.name, run.result.sea_mm2);
//! ```

// Range checks are written `!(x > 0.0)` on purpose: NaN fails them, as it must.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod error;
pub use error::{BenchError, Result};

pub mod lasa;
pub mod lasa_bench;
pub mod odmp;
pub mod orientation_bench;
pub mod plot;
pub mod synthetic;
