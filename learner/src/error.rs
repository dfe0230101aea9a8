//! The learner's one error type. Each variant says which input was wrong (the demonstration and
//! sample, the setting, the file, the model part), the offending value, and what to change.
//!
//! ```
//! use learner::demo::{preprocess, RawDemo};
//! use learner::error::{DemoProblem, LearnerError};
//! let raw = RawDemo {
//!     name: "d0".into(),
//!     t: vec![0.0, 0.1, 0.1, 0.3],
//!     x: vec![vec![1.0], vec![0.5], vec![0.2], vec![0.0]],
//!     xd: None,
//! };
//! match preprocess(vec![raw]) {
//!     Err(LearnerError::Demo { demo, sample: Some(2), problem: DemoProblem::TimeNotIncreasing { .. } }) => {
//!         assert_eq!(demo, "d0")
//!     }
//!     other => panic!("{other:?}"),
//! }
//! ```

use crate::orientation::OrientationCertificate;
use crate::position::Certificate;

/// Result alias for the learner crate.
pub type Result<T, E = LearnerError> = std::result::Result<T, E>;

/// Everything that can go wrong while loading data, learning or checking a model.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    /// A demonstration, or one of its samples, that cannot be learned from.
    #[error("demo '{demo}'{}: {problem}", at_sample(*sample))]
    Demo {
        /// The demonstration's name.
        demo: String,
        /// The sample, when the problem is at one.
        sample: Option<usize>,
        /// What is wrong.
        problem: DemoProblem,
    },
    /// A learner was given no demonstrations.
    #[error("{learner}: no demonstrations given; record at least one")]
    NoDemos {
        /// Which learner (or step) was called.
        learner: &'static str,
    },
    /// A setting outside the range the learner works with.
    #[error("invalid setting: {setting} = {value}; {expected}")]
    Setting {
        /// The setting, as its field is named (e.g. `position gamma`).
        setting: &'static str,
        /// The value given.
        value: String,
        /// What is accepted (and what to do).
        expected: String,
    },
    /// The training data cannot support the model asked for.
    #[error("{fit}: {problem}")]
    Data {
        /// The fit, with its size (e.g. `GMM on [x; ẋ] (K = 40, 100 training samples)`).
        fit: String,
        /// What the data lack.
        problem: DataProblem,
    },
    /// Parameters that do not form a valid model (given to a constructor or read from a file).
    #[error("{model}, {part}: {problem}")]
    Model {
        /// Which kind of model (`GMM`, `gating`, `position model`, `warp`, …).
        model: &'static str,
        /// Which part of it (`component 3`, `M_p`, `layer 2`, …).
        part: String,
        /// What is wrong with that part.
        problem: String,
    },
    /// An I/O operation on a named file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// A file exists but is not what it should be (format, version, hash, content).
    #[error("{path}: {problem}")]
    BadFile {
        /// The file (or the label a text was parsed under).
        path: String,
        /// What is wrong with it.
        problem: FileProblem,
    },
    /// The convex solver did not reach an optimum.
    #[error("convex solver: {problem}")]
    Solver {
        /// How it failed.
        problem: SolverProblem,
    },
    /// A trained position model failed its certificate (never returned as a success).
    #[error(
        "position certificate failed: LMI max eigenvalues {:?}, min eig M_p {:.3e}, equilibrium \
         residual {:.3e}, far starts converged {}/{}; try another K, a smaller gamma or more demonstrations",
        .0.lmi_max_eig, .0.m_p_min_eig, .0.equilibrium_residual, .0.far_starts_converged, .0.far_starts_total
    )]
    PositionCertificate(Box<Certificate>),
    /// A trained orientation model failed its certificate (never returned as a success).
    #[error("orientation certificate failed: {}; try another K or more demonstrations", .0.summary())]
    OrientationCertificate(Box<OrientationCertificate>),
}

fn at_sample(s: Option<usize>) -> String {
    s.map(|i| format!(", sample {i}")).unwrap_or_default()
}

/// What is wrong with a demonstration ([`LearnerError::Demo`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DemoProblem {
    /// Not one sample (or zero-dimensional samples).
    #[error("no samples (or zero-dimensional samples)")]
    NoSamples,
    /// Two per-sample sequences of different lengths.
    #[error("{got} {counted} for {expected} {per}")]
    Lengths {
        /// What was counted (`times`, `velocities`, …).
        counted: &'static str,
        /// How many there are.
        got: usize,
        /// What they should match (`positions`, `quaternions`, …).
        per: &'static str,
        /// How many of those there are.
        expected: usize,
    },
    /// A sample of another dimension than the first demonstration's.
    #[error("dimension {got} differs from the first demo's {expected}")]
    Dimension {
        /// This sample's dimension.
        got: usize,
        /// The first demonstration's.
        expected: usize,
    },
    /// A NaN or infinite value.
    #[error("{quantity} is not finite ({value})")]
    NonFinite {
        /// Which value (`coordinate 1`, `time`, `velocity`, `quaternion`, `angular velocity`).
        quantity: String,
        /// The value as recorded.
        value: String,
    },
    /// A time that is not after the previous sample's.
    #[error("time {time} does not increase (previous {previous})")]
    TimeNotIncreasing {
        /// This sample's time.
        time: f64,
        /// The previous sample's.
        previous: f64,
    },
    /// Too short to differentiate.
    #[error("{got} (distinct) samples; a demonstration needs at least {need}")]
    TooFewSamples {
        /// Samples left (after merging duplicates).
        got: usize,
        /// The minimum.
        need: usize,
    },
    /// Every velocity is zero.
    #[error("every velocity is zero (the demonstration never moves)")]
    NeverMoves,
    /// The orientation never changes.
    #[error("the orientation is constant (turns at most {max_turn_rad:.1e} rad): nothing to learn")]
    ConstantOrientation {
        /// The largest angle from the first sample, rad.
        max_turn_rad: f64,
    },
    /// A quaternion that is not a unit quaternion at all.
    #[error(
        "quaternion norm {norm:.4} is far from 1 (more than {tolerance} off): not a unit quaternion; \
         check the column order (t,qw,qx,qy,qz)"
    )]
    NotUnit {
        /// Its norm.
        norm: f64,
        /// The largest deviation that is repaired instead.
        tolerance: f64,
    },
    /// The goal orientation equals the start.
    #[error(
        "the goal equals the start (they differ by {angle_rad:.1e} rad): a point-to-point model cannot \
         leave a goal it starts at; split the demo into motions between distinct orientations"
    )]
    GoalIsStart {
        /// The angle between start and goal, rad.
        angle_rad: f64,
    },
}

/// What the training data lack ([`LearnerError::Data`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum DataProblem {
    /// No rows or no columns.
    #[error("empty data ({rows} × {cols})")]
    Empty {
        /// Samples.
        rows: usize,
        /// Dimensions.
        cols: usize,
    },
    /// A NaN or infinite entry.
    #[error("sample {sample}, dimension {dim} is {value}")]
    NonFinite {
        /// The row.
        sample: usize,
        /// The column.
        dim: usize,
        /// The entry.
        value: f64,
    },
    /// Fewer samples than the mixture has parameters.
    #[error(
        "{samples} samples are fewer than the {params} parameters of a {k}-component GMM in {dim} \
         dimensions; use fewer components or more data"
    )]
    FewerSamplesThanParameters {
        /// Samples.
        samples: usize,
        /// Parameters of the mixture.
        params: usize,
        /// Components.
        k: usize,
        /// Dimensions.
        dim: usize,
    },
    /// A dimension in which every sample has the same value.
    #[error(
        "dimension {dim} has zero variance (every sample is {value}); drop it or record motion along it"
    )]
    ZeroVariance {
        /// The column.
        dim: usize,
        /// The common value.
        value: f64,
    },
    /// More components than distinct samples.
    #[error("K = {k} exceeds the {distinct} distinct samples; use a smaller K")]
    TooFewDistinct {
        /// Components asked for.
        k: usize,
        /// Distinct samples.
        distinct: usize,
    },
    /// EM's log-likelihood stopped being finite.
    #[error("log-likelihood became non-finite (data too degenerate for K); use a smaller K")]
    Degenerate,
    /// Demonstrations that never leave the goal.
    #[error("the demonstrations never leave the goal (data radius 0)")]
    NoExtent,
}

/// What is wrong with a file ([`LearnerError::BadFile`]).
#[derive(Debug, thiserror::Error)]
pub enum FileProblem {
    /// Not parseable JSON.
    #[error("not JSON: {0}")]
    NotJson(String),
    /// Another format's file.
    #[error("not a {expected} file")]
    WrongFormat {
        /// The format tag this reader wants.
        expected: &'static str,
    },
    /// A version this build does not read.
    #[error("version {version} is not supported (this build reads versions 1 to {newest})")]
    UnsupportedVersion {
        /// The file's version (0 if missing).
        version: u64,
        /// The newest this build reads.
        newest: u32,
    },
    /// JSON of the right format whose content does not parse.
    #[error("malformed {what}: {detail}")]
    Malformed {
        /// What was being read (`model`, `pose model`).
        what: &'static str,
        /// The parser's message.
        detail: String,
    },
    /// A feature the file's version cannot hold.
    #[error("a version {version} file cannot carry {feature}")]
    VersionCannotCarry {
        /// The file's version.
        version: u32,
        /// The feature (`a warp`, `per-axis warp widths (axis_sigma)`).
        feature: &'static str,
    },
    /// A version higher than the content needs.
    #[error("version {version} does not match the content (a version {needed} model)")]
    VersionMismatch {
        /// The file's version.
        version: u32,
        /// The version the content needs.
        needed: u32,
    },
    /// The content hash does not match.
    #[error("content hash mismatch (file says {stored}, content is {computed}): edited or corrupt")]
    HashMismatch {
        /// The hash in the file.
        stored: String,
        /// The hash of the content.
        computed: String,
    },
    /// A model filed for another task than the one it is asked for.
    #[error("a model of task {found:?}, not of {wanted:?}; train one for {wanted:?}")]
    WrongTask {
        /// The task the file says it is for.
        found: String,
        /// The task it was asked for.
        wanted: String,
    },
    /// A model file without the task it is for.
    #[error("names no task (a model file must say which task it was trained for); retrain it")]
    NoTask,
    /// A stored certificate that failed.
    #[error("a stored certificate is not ok; refusing to load an unverified model")]
    Uncertified,
    /// Parameters that do not form a valid model.
    #[error("{0}")]
    InvalidModel(Box<LearnerError>),
    /// A CSV header other than the accepted ones.
    #[error("header '{header}': expected {expected}")]
    CsvHeader {
        /// The header line.
        header: String,
        /// The accepted headers.
        expected: &'static str,
    },
    /// A CSV line that does not parse.
    #[error("line {line}: {problem}")]
    CsvLine {
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        problem: String,
    },
    /// No data rows at all.
    #[error("no data rows")]
    Empty,
}

/// How the convex solver failed ([`LearnerError::Solver`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SolverProblem {
    /// A program without variables.
    #[error("the program has no variables")]
    NoVariables,
    /// NaN or infinity in the program's data.
    #[error("non-finite coefficient {value} in the program's data (check the input data)")]
    NonFinite {
        /// The coefficient.
        value: f64,
    },
    /// clarabel refused the settings or the problem.
    #[error("clarabel rejected the {what}: {detail}")]
    Rejected {
        /// `settings` or `problem`.
        what: &'static str,
        /// clarabel's message.
        detail: String,
    },
    /// clarabel stopped without an optimum.
    #[error(
        "clarabel ended with status {status} after {iterations} iterations (infeasible constraints \
         or badly scaled data)"
    )]
    Status {
        /// The solver status.
        status: String,
        /// Iterations run.
        iterations: u32,
    },
    /// The learned position metric cannot be inverted.
    #[error("the learned metric M_p is singular")]
    SingularMetric,
    /// The orientation metric step found no metric for the current `A_k`.
    #[error("orientation metric step: no metric keeps the current A_k feasible (margin {margin:e})")]
    NoFeasibleMetric {
        /// The best margin found (negative).
        margin: f64,
    },
}

impl LearnerError {
    /// A setting error (shorthand for the many range checks).
    pub(crate) fn setting(setting: &'static str, value: impl ToString, expected: impl Into<String>) -> Self {
        LearnerError::Setting { setting, value: value.to_string(), expected: expected.into() }
    }

    /// A model-parameter error.
    pub(crate) fn model(model: &'static str, part: impl Into<String>, problem: impl Into<String>) -> Self {
        LearnerError::Model { model, part: part.into(), problem: problem.into() }
    }

    /// A file error.
    pub(crate) fn file(path: impl Into<String>, problem: FileProblem) -> Self {
        LearnerError::BadFile { path: path.into(), problem }
    }

    /// A demonstration error.
    pub(crate) fn demo(demo: &str, sample: Option<usize>, problem: DemoProblem) -> Self {
        LearnerError::Demo { demo: demo.into(), sample, problem }
    }
}
