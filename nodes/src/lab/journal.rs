//! The trainer's journal: the training requests it has accepted (answered "queued") and not yet
//! answered, kept on disk so that a trainer restarted during a session answers every one of them.
//!
//! The trainer writes the journal through its context (`ctx.persist`, atomic) *before* it answers
//! a request "queued", and again after it has answered one; a trainer that finds its journal when
//! it starts is a restart: it re-reads the demonstrations of its demo store (what it had received
//! is there, not on the bus any more) and trains the journaled requests again, counting them in
//! [`Journal::retrained`] (which `cdsp lab` reports). The journal lives in the node's state
//! directory (`nodes::lab::spec::SessionSpec::state_dir`), not in its settings, so a replayed
//! trainer keeps none.
//!
//! ```
//! use nodes::lab::journal::Journal;
//! let req = lcmtypes::cdsp::TrainRequest { request_id: 3, task: "pouring".into(), ..Default::default() };
//! let j = Journal { requests: vec![(req.clone(), vec![3, 7])], retrained: 1 };
//! let back = Journal::parse(std::path::Path::new("journal.json"), &j.to_bytes()).unwrap();
//! assert_eq!(back.requests, vec![(req, vec![3, 7])]);
//! assert_eq!(back.retrained, 1);
//! ```

use crate::NodeError;
use lcmtypes::{cdsp, LcmMessage};
use serde_json::{json, Value};
use std::path::Path;

/// The journal's file name in the node's state directory.
pub const JOURNAL_FILE: &str = "journal.json";

/// What the trainer owes: the accepted requests, each with the request ids it answers.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Journal {
    /// Accepted, unanswered requests, in queue order, each with its waiters.
    pub requests: Vec<(cdsp::TrainRequest, Vec<i64>)>,
    /// Requests trained again after a restart, over the session.
    pub retrained: u64,
}

impl Journal {
    /// The journal as JSON bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let reqs: Vec<Value> = self
            .requests
            .iter()
            .map(|(r, waiters)| json!({ "request": r.to_json(), "waiters": waiters }))
            .collect();
        let v = json!({ "requests": reqs, "retrained": self.retrained });
        serde_json::to_vec_pretty(&v).expect("a JSON value serializes")
    }

    /// Reads a journal written by [`Journal::to_bytes`]; `path` names it in errors.
    pub fn parse(path: &Path, bytes: &[u8]) -> Result<Self, NodeError> {
        let bad = |why: String| NodeError::Load { path: path.to_path_buf(), source: why.into() };
        let v: Value = serde_json::from_slice(bytes).map_err(|e| bad(format!("not JSON: {e}")))?;
        let mut j = Journal { requests: Vec::new(), retrained: v["retrained"].as_u64().unwrap_or(0) };
        for (i, e) in
            v["requests"].as_array().ok_or_else(|| bad("no `requests` list".into()))?.iter().enumerate()
        {
            let r = cdsp::TrainRequest::from_json(&e["request"])
                .map_err(|err| bad(format!("request {i}: {err}")))?;
            let waiters: Vec<i64> = e["waiters"]
                .as_array()
                .map(|w| w.iter().filter_map(Value::as_i64).collect())
                .unwrap_or_default();
            let waiters = if waiters.is_empty() { vec![r.request_id] } else { waiters };
            j.requests.push((r, waiters));
        }
        Ok(j)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_damaged_journal_is_an_error_naming_the_file() {
        let p = Path::new("/s/state/trainer/journal.json");
        let e = Journal::parse(p, b"{\"requests\": 3}").unwrap_err().to_string();
        assert!(e.contains("journal.json") && e.contains("requests"), "{e}");
        assert!(Journal::parse(p, b"{").is_err());
        let empty = Journal::parse(p, &Journal::default().to_bytes()).unwrap();
        assert_eq!(empty, Journal::default());
    }
}
