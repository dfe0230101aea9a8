//! Orientation model JSON: the model carries its own `format` and `version` fields (no hash:
//! on disk it lives inside pose model files, [`crate::pose`], whose envelope hashes it).
//!
//! ```no_run
//! # fn f(model: &learner::orientation::OrientationModel) {
//! use learner::orientation::OrientationModel;
//! let text = model.to_json().unwrap();
//! let back = OrientationModel::from_json(&text, "orientation.json").unwrap();
//! assert_eq!(back.to_json().unwrap(), text);
//! # }
//! ```

use super::OrientationModel;
use crate::error::{FileProblem, LearnerError, Result};

/// Format tag of a serialised orientation model.
pub const FORMAT: &str = "cdsp-orientation";
/// Version of the serialised orientation model.
pub const VERSION: u32 = 1;

impl OrientationModel {
    /// Serialise to JSON.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| LearnerError::model("orientation model", "JSON", e.to_string()))
    }

    /// Parse from JSON (format and version checked, gating rebuilt).
    pub fn from_json(s: &str, path: &str) -> Result<Self> {
        let bf = |problem: FileProblem| LearnerError::file(path, problem);
        let mut m: OrientationModel = serde_json::from_str(s)
            .map_err(|e| bf(FileProblem::Malformed { what: "orientation model", detail: e.to_string() }))?;
        if m.format != FORMAT {
            return Err(bf(FileProblem::WrongFormat { expected: FORMAT }));
        }
        if m.version != VERSION {
            return Err(bf(FileProblem::UnsupportedVersion { version: m.version.into(), newest: VERSION }));
        }
        m.rebuild()?;
        Ok(m)
    }
}
