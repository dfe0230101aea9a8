//! The hashed, versioned envelope every model file of the learner is written in (position
//! models, [`crate::position::save`]; pose models, [`crate::pose::PoseModel::save`]):
//!
//! ```text
//! { "format": "<tag>", "version": <n>, <the body's fields>, "sha256": "<hex>" }
//! ```
//!
//! `sha256` is taken over the compact JSON of the format, version and body, in that order, so a
//! reader detects any edit or corruption of the content. A file may also carry a `"task"` after
//! its version: the task the model was trained for ([`Envelope::to_json_for`]). The task is a
//! label outside the hash, so a model's content hash names its dynamics alone (the same model
//! has the same hash whatever it was filed under); it guards against mix-ups, not forgery. A reader accepts
//! versions 1 to the newest it knows; the format decides which version a body needs (a file is
//! written with the lowest version that holds it, so older readers keep reading what they can,
//! and refuse what they would misread).
//!
//! ```
//! use learner::model_file::Envelope;
//! #[derive(serde::Serialize, serde::Deserialize)]
//! struct Body {
//!     gain: f64,
//! }
//! const GAINS: Envelope = Envelope { format: "example.gain", newest: 1, noun: "gain" };
//! let text = GAINS.to_json(1, &Body { gain: 0.5 });
//! let back: Body = GAINS.from_json("mem", &text, |_, _| Ok(())).unwrap();
//! assert_eq!(back.gain, 0.5);
//! let edited = text.replace("0.5", "0.6");
//! assert!(GAINS.from_json::<Body>("mem", &edited, |_, _| Ok(())).is_err());
//! ```

use crate::error::{FileProblem, LearnerError, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// One model-file format: its tag and the newest version this build reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Envelope {
    /// The `format` tag.
    pub format: &'static str,
    /// The newest version this build reads (and the newest it writes).
    pub newest: u32,
    /// What the body is called in messages ("model", "pose model").
    pub noun: &'static str,
}

/// What the hash covers: the file without its `sha256`.
#[derive(Serialize)]
struct Hashed<'a, B> {
    format: &'a str,
    version: u32,
    #[serde(flatten)]
    body: &'a B,
}

#[derive(Serialize)]
struct Sealed<'a, B> {
    format: &'a str,
    version: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    task: Option<&'a str>,
    #[serde(flatten)]
    body: &'a B,
    sha256: String,
}

#[derive(Deserialize)]
struct Opened<B> {
    version: u32,
    #[serde(default)]
    task: Option<String>,
    #[serde(flatten)]
    body: B,
    sha256: String,
}

impl Envelope {
    /// sha256 (hex) of the compact JSON of `{format, version, body…}`.
    pub fn content_hash<B: Serialize>(&self, version: u32, body: &B) -> String {
        let bytes = serde_json::to_vec(&Hashed { format: self.format, version, body })
            .expect("model bodies serialise");
        hex::encode(Sha256::digest(&bytes))
    }

    /// The file's text (pretty JSON) for `body` written as `version`.
    pub fn to_json<B: Serialize>(&self, version: u32, body: &B) -> String {
        self.sealed(version, None, body)
    }

    /// The file's text for `body` written as `version`, labelled with the `task` it is for.
    pub fn to_json_for<B: Serialize>(&self, version: u32, task: &str, body: &B) -> String {
        self.sealed(version, Some(task), body)
    }

    fn sealed<B: Serialize>(&self, version: u32, task: Option<&str>, body: &B) -> String {
        let sha256 = self.content_hash(version, body);
        serde_json::to_string_pretty(&Sealed { format: self.format, version, task, body, sha256 })
            .expect("model bodies serialise")
    }

    /// Parse a file's text: format tag, supported version, shape of the body, then
    /// `check(version, &body)` (the format's own rule of which version holds which content), then
    /// the content hash. `name` (a path, or any label) is used in errors.
    pub fn from_json<B: Serialize + DeserializeOwned>(
        &self,
        name: &str,
        text: &str,
        check: impl FnOnce(u32, &B) -> std::result::Result<(), FileProblem>,
    ) -> Result<B> {
        self.open(name, text, check).map(|(body, _)| body)
    }

    /// [`Envelope::from_json`], also giving the file's task label (None: it has none).
    pub fn open<B: Serialize + DeserializeOwned>(
        &self,
        name: &str,
        text: &str,
        check: impl FnOnce(u32, &B) -> std::result::Result<(), FileProblem>,
    ) -> Result<(B, Option<String>)> {
        let bf = |problem: FileProblem| LearnerError::file(name, problem);
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| bf(FileProblem::NotJson(e.to_string())))?;
        if v.get("format").and_then(|f| f.as_str()) != Some(self.format) {
            return Err(bf(FileProblem::WrongFormat { expected: self.format }));
        }
        let version = v.get("version").and_then(|f| f.as_u64()).unwrap_or(0);
        if version == 0 || version > self.newest as u64 {
            return Err(bf(FileProblem::UnsupportedVersion { version, newest: self.newest }));
        }
        let f: Opened<B> = serde_json::from_value(v)
            .map_err(|e| bf(FileProblem::Malformed { what: self.noun, detail: e.to_string() }))?;
        check(f.version, &f.body).map_err(bf)?;
        let computed = self.content_hash(f.version, &f.body);
        if computed != f.sha256 {
            return Err(bf(FileProblem::HashMismatch { stored: f.sha256, computed }));
        }
        Ok((f.body, f.task))
    }
}

/// Write a model file's text.
pub fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).map_err(|e| LearnerError::Io { path: path.display().to_string(), source: e })
}

/// Read a model file's text.
pub fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path)
        .map_err(|e| LearnerError::Io { path: path.display().to_string(), source: e })
}
