//! Position model files: the model and its certificate in the shared hashed, versioned
//! envelope ([`crate::model_file`]), format `cdsp.position_model`.
//!
//! Version 1: Eq. 8 in `x`. Version 2 adds the optional warp; version 3 its per-axis bump
//! widths (3-D data of unequal extents). A file is written with the lowest version that holds
//! the model, so older readers keep reading what they can, and never silently drop (or
//! misread) a feature they do not know. A stored certificate that is not ok is refused.
//!
//! ```no_run
//! # fn f(model: &learner::position::PositionModel, cert: &learner::position::Certificate) {
//! use learner::position;
//! let text = position::to_json(model, cert);
//! let (back, _) = position::from_json("model.json", &text).unwrap();
//! assert_eq!(position::content_hash(&back, cert), position::content_hash(model, cert));
//! # }
//! ```

use super::{Certificate, PositionModel};
use crate::error::{FileProblem, LearnerError, Result};
use crate::model_file::{self, Envelope};
use serde::{Deserialize, Serialize};
use std::path::Path;

const FILE: Envelope = Envelope { format: "cdsp.position_model", newest: 3, noun: "model" };

/// The lowest file version that holds `model`.
fn file_version(model: &PositionModel) -> u32 {
    match &model.warp {
        None => 1,
        Some(w) if w.has_axis_widths() => 3,
        Some(_) => 2,
    }
}

#[derive(Serialize, Deserialize)]
struct Body {
    model: PositionModel,
    certificate: Certificate,
}

#[derive(Serialize)]
struct BodyRef<'a> {
    model: &'a PositionModel,
    certificate: &'a Certificate,
}

/// sha256 over the canonical serialisation of model + certificate.
pub fn content_hash(model: &PositionModel, cert: &Certificate) -> String {
    FILE.content_hash(file_version(model), &BodyRef { model, certificate: cert })
}

/// Serialise a model and its certificate to JSON text.
pub fn to_json(model: &PositionModel, cert: &Certificate) -> String {
    FILE.to_json(file_version(model), &BodyRef { model, certificate: cert })
}

/// Parse a model file's text; `name` is used in errors.
pub fn from_json(name: &str, text: &str) -> Result<(PositionModel, Certificate)> {
    let bf = |problem: FileProblem| LearnerError::file(name, problem);
    let body: Body = FILE.from_json(name, text, |version, b: &Body| {
        let warp = b.model.warp.as_ref();
        if version == 1 && warp.is_some() {
            return Err(FileProblem::VersionCannotCarry { version, feature: "a warp" });
        }
        if version < 3 && warp.is_some_and(|w| w.has_axis_widths()) {
            return Err(FileProblem::VersionCannotCarry {
                version,
                feature: "per-axis warp widths (axis_sigma)",
            });
        }
        let needed = file_version(&b.model);
        if version != needed {
            return Err(FileProblem::VersionMismatch { version, needed });
        }
        Ok(())
    })?;
    let (mut model, certificate) = (body.model, body.certificate);
    model.rebuild().map_err(|e| bf(FileProblem::InvalidModel(Box::new(e))))?;
    if !certificate.ok {
        return Err(bf(FileProblem::Uncertified));
    }
    Ok((model, certificate))
}

/// Write a model file.
pub fn save(path: &Path, model: &PositionModel, cert: &Certificate) -> Result<()> {
    model_file::write(path, &to_json(model, cert))
}

/// Read and verify a model file.
pub fn load(path: &Path) -> Result<(PositionModel, Certificate)> {
    from_json(&path.display().to_string(), &model_file::read(path)?)
}
