//! `cdsp lab`'s supervision of its nodes: a node that dies during the session (a crash, a
//! `kill -9`) is started again with the same command line, at most [`MAX_RESTARTS`] times, if it
//! can resume ([`restartable`]); what the restarts cost goes into `report.json` ([`restart_costs`]).
//!
//! Resuming is the nodes' own work: the trainer answers the requests of its journal and re-reads
//! its demo store, the generator reloads the persisted models, the demonstrator re-records lost
//! demonstrations and repeats a trial whose plan was lost in a restart; in lockstep a restarted follower joins
//! the running session at the tick the driver is waiting on (the driver repeats that tick's
//! clock until every follower answers, for `lcm.ack_timeout_s`). The driver (it owns the
//! simulated world), the demonstrator (it owns the session's script) and the session recorder
//! (its log would have a hole) cannot resume: their death still ends the session.
//!
//! ```
//! # use crate::cmd::lab_supervise::restartable;
//! use nodes::lab::registry::LabNode;
//! assert!(restartable(LabNode::Trainer));
//! assert!(!restartable(LabNode::BaxterDriver));
//! ```

use super::lab::Proc;
use nodes::lab::registry::LabNode;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;

/// Restarts of one node in one session, at most.
pub const MAX_RESTARTS: u32 = 3;

/// Whether a dead `node` is started again (see the module docs).
pub fn restartable(node: LabNode) -> bool {
    matches!(node, LabNode::Trainer | LabNode::DemoLogger | LabNode::PoseGenerator)
}

/// One supervised node process.
pub struct Supervised {
    /// Which node.
    pub node: LabNode,
    /// Its current process.
    pub proc: Proc,
    /// How often it was started again.
    pub restarts: u32,
    /// It exited successfully (the session's end).
    pub finished: bool,
}

impl Supervised {
    /// A node just started.
    pub fn new(node: LabNode, proc: Proc) -> Self {
        Self { node, proc, restarts: 0, finished: false }
    }
    /// Whether it may be started again now that it died.
    pub fn may_restart(&self) -> bool {
        restartable(self.node) && self.restarts < MAX_RESTARTS
    }
    /// Replaces the dead process with its restart.
    pub fn restart(&mut self, proc: Proc) {
        self.proc = proc;
        self.restarts += 1;
    }
    /// Why it is not started again (for the error).
    pub fn gave_up(&self) -> String {
        if !restartable(self.node) {
            format!(" ({} cannot resume a session: the session ends)", self.node.name())
        } else {
            format!(" after {} restarts (at most {MAX_RESTARTS})", self.restarts)
        }
    }
}

/// `report.json`'s `restarts`: per node that was restarted or whose restart cost something, its
/// restarts and the costs. `demonstrator` is the `restart_costs` of the demonstrator's results
/// (re-recorded demonstrations are the demo logger's, repeated trials the generator's),
/// `journal` the trainer's journal (requests trained again).
/// Empty for a session without a restart.
pub fn restart_costs(
    restarts: &BTreeMap<LabNode, u32>,
    demonstrator: &Value,
    journal: &Path,
) -> BTreeMap<&'static str, BTreeMap<&'static str, u64>> {
    let retrained = std::fs::read(journal)
        .ok()
        .and_then(|b| nodes::lab::journal::Journal::parse(journal, &b).ok())
        .map_or(0, |j| j.retrained);
    let cost = |k: &str| demonstrator[k].as_u64().unwrap_or(0);
    let mut out: BTreeMap<&'static str, BTreeMap<&'static str, u64>> = BTreeMap::new();
    let mut put = |node: LabNode, key: &'static str, n: u64| {
        if n > 0 {
            out.entry(node.name()).or_default().insert(key, n);
        }
    };
    for (&node, &n) in restarts {
        put(node, "restarts", u64::from(n));
    }
    put(LabNode::DemoLogger, "re_recorded_demonstrations", cost("re_recorded_demonstrations"));
    put(LabNode::DemoLogger, "retrainings", cost("retrainings"));
    put(LabNode::PoseGenerator, "repeated_trials", cost("repeated_trials"));
    put(LabNode::Trainer, "retrained_requests", retrained);
    out
}

/// One line per node of `restarts` for report.md.
pub fn describe(restarts: &Value) -> Vec<String> {
    let Some(m) = restarts.as_object() else { return Vec::new() };
    m.iter()
        .map(|(node, c)| {
            let parts: Vec<String> = c
                .as_object()
                .into_iter()
                .flatten()
                .map(|(k, v)| format!("{} {}", k.replace('_', " "), v))
                .collect();
            format!("- {node}: {}", parts.join(", "))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn costs_go_to_the_node_that_caused_them_and_none_means_empty() {
        let dir = tempfile::tempdir().unwrap();
        let journal = dir.path().join("journal.json");
        let none = restart_costs(&BTreeMap::from([(LabNode::Trainer, 0)]), &Value::Null, &journal);
        assert!(none.is_empty());
        let j = nodes::lab::journal::Journal { requests: Vec::new(), retrained: 1 };
        std::fs::write(&journal, j.to_bytes()).unwrap();
        let dem = json!({"re_recorded_demonstrations": 1, "repeated_trials": 2});
        let r = restart_costs(
            &BTreeMap::from([(LabNode::Trainer, 1), (LabNode::DemoLogger, 1), (LabNode::PoseGenerator, 0)]),
            &dem,
            &journal,
        );
        assert_eq!(
            json!(r),
            json!({
                "demo_logger": {"restarts": 1, "re_recorded_demonstrations": 1},
                "pose_generator": {"repeated_trials": 2},
                "trainer": {"restarts": 1, "retrained_requests": 1},
            })
        );
        assert_eq!(describe(&json!(r))[1], "- pose_generator: repeated trials 2");
    }
}
