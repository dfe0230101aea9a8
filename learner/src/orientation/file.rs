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
use crate::error::{LearnerError, Result};

/// Format tag of a serialised orientation model.
pub const FORMAT: &str = "cdsp-orientation";
/// Version of the serialised orientation model.
pub const VERSION: u32 = 1;

impl OrientationModel {
    /// Serialise to JSON.
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| LearnerError::InvalidData { what: format!("orientation model: {e}") })
    }

    /// Parse from JSON (format and version checked, gating rebuilt).
    pub fn from_json(s: &str, path: &str) -> Result<Self> {
        let mut m: OrientationModel = serde_json::from_str(s)
            .map_err(|e| LearnerError::BadFile { path: path.into(), what: e.to_string() })?;
        if m.format != FORMAT || m.version != VERSION {
            return Err(LearnerError::BadFile {
                path: path.into(),
                what: format!("format {} v{} is not {FORMAT} v{VERSION}", m.format, m.version),
            });
        }
        m.rebuild()?;
        Ok(m)
    }
}
