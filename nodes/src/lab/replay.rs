//! Rebuilding a lab node from what it said about itself in a log, for `cdsp replay`.
//!
//! Every lab node publishes its settings once at start on `CONFIG_<NODE>` (`cdsp.node_config_t`:
//! seed, heartbeat period, settings as JSON). [`NodeSetup::from_config`] reads that message back,
//! [`NodeSetup::set`] applies a what-if change (`--set KEY=VALUE`), and [`NodeSetup::build`]
//! constructs the node and hands it, with a host set up as in the recorded run, to a
//! [`NodeVisitor`] (the node types differ, so the caller's code is generic over [`Node`]).
//!
//! ```
//! use nodes::lab::registry::LabNode;
//! use nodes::lab::replay::{NodeSetup, NodeVisitor};
//! use nodes::runtime::{Node, NodeHost};
//!
//! struct Name;
//! impl NodeVisitor for Name {
//!     type Output = String;
//!     fn visit<N: Node>(self, host: NodeHost<N>) -> String {
//!         host.node().name().to_owned()
//!     }
//! }
//! let cfg = lcmtypes::cdsp::NodeConfig {
//!     utime: 0,
//!     node: "pose_generator".into(),
//!     seed: 1004,
//!     heartbeat_us: 1_000_000,
//!     settings: r#"{"timeout_s": 40.0}"#.into(),
//! };
//! let mut setup = NodeSetup::from_config(LabNode::PoseGenerator, &cfg).unwrap();
//! setup.set("timeout_s=20").unwrap();
//! assert!(setup.set("timeout=20").unwrap_err().to_string().contains("timeout_s"));
//! assert_eq!(setup.build(Name).unwrap(), "pose_generator");
//! ```

use super::demo_logger::{DemoLogger, DemoLoggerConfig};
use super::demonstrator::{Demonstrator, SessionConfig};
use super::driver::{BaxterDriver, DriverConfig};
use super::generator::{GeneratorConfig, PoseGenerator};
use super::registry::LabNode;
use super::trainer::{Trainer, TrainerConfig};
use crate::runtime::{Node, NodeHost};
use crate::NodeError;
use serde_json::Value;

/// Code run on a rebuilt node, whatever its type.
pub trait NodeVisitor {
    /// What it returns.
    type Output;
    /// Called with the node in a host seeded and timed as in the recorded run.
    fn visit<N: Node>(self, host: NodeHost<N>) -> Self::Output;
}

/// A node's set-up as read from its configuration message, possibly changed.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSetup {
    /// Which node.
    pub node: LabNode,
    /// Its RNG seed.
    pub seed: u64,
    /// Its heartbeat period (µs; 0: none).
    pub heartbeat_us: i64,
    /// Its settings (the JSON object its configuration carried).
    pub settings: Value,
}

fn bad(what: impl Into<String>, why: impl Into<String>) -> NodeError {
    NodeError::rejected(what, why)
}

impl NodeSetup {
    /// Reads a `node_config_t` of `node`; a config of another node or settings that are not a
    /// JSON object are errors saying so.
    pub fn from_config(node: LabNode, cfg: &lcmtypes::cdsp::NodeConfig) -> Result<Self, NodeError> {
        if cfg.node != node.name() {
            return Err(bad(
                format!("configuration of {}", node.name()),
                format!("the message is {}'s", cfg.node),
            ));
        }
        let settings: Value = serde_json::from_str(&cfg.settings)
            .map_err(|e| bad(format!("{}'s settings", node.name()), format!("not JSON: {e}")))?;
        if !settings.is_object() {
            return Err(bad(format!("{}'s settings", node.name()), "not a JSON object"));
        }
        Ok(Self { node, seed: cfg.seed.max(0) as u64, heartbeat_us: cfg.heartbeat_us, settings })
    }

    /// Applies `KEY=VALUE`: `seed=N`, or a setting by its dotted path (`timeout_s=20`,
    /// `tol=[0.002,0.03]`). VALUE is JSON when it parses as JSON, a string otherwise. A key the
    /// node's settings do not have is an error listing those it has.
    pub fn set(&mut self, assignment: &str) -> Result<(), NodeError> {
        let what = format!("--set {assignment}");
        let Some((key, text)) = assignment.split_once('=') else {
            return Err(bad(what, "expected KEY=VALUE"));
        };
        let value: Value = serde_json::from_str(text).unwrap_or_else(|_| Value::String(text.to_owned()));
        if key == "seed" {
            self.seed = value.as_u64().ok_or_else(|| bad(&what, "the seed is a non-negative integer"))?;
            return Ok(());
        }
        let mut at = &mut self.settings;
        let parts: Vec<&str> = key.split('.').collect();
        for (i, part) in parts.iter().enumerate() {
            let obj = at
                .as_object_mut()
                .ok_or_else(|| bad(&what, format!("{} is not a table of settings", parts[..i].join("."))))?;
            if !obj.contains_key(*part) {
                let keys: Vec<&str> = obj.keys().map(String::as_str).collect();
                return Err(bad(
                    &what,
                    format!(
                        "{} has no setting {part:?}; it has: seed, {}",
                        self.node.name(),
                        keys.join(", ")
                    ),
                ));
            }
            at = obj.get_mut(*part).expect("checked");
        }
        *at = value;
        Ok(())
    }

    fn host<N: Node>(&self, node: N) -> NodeHost<N> {
        let h = NodeHost::new(node, self.seed);
        if self.heartbeat_us > 0 {
            h.with_heartbeat(self.heartbeat_us)
        } else {
            h
        }
    }

    fn settings<T: serde::de::DeserializeOwned>(&self) -> Result<T, NodeError> {
        serde_json::from_value(self.settings.clone())
            .map_err(|e| bad(format!("{}'s settings", self.node.name()), e.to_string()))
    }

    /// Builds the node as its settings say and runs `v` on it. The session recorder is not
    /// replayable (it only writes what it hears): an error.
    pub fn build<V: NodeVisitor>(&self, v: V) -> Result<V::Output, NodeError> {
        Ok(match self.node {
            LabNode::BaxterDriver => v.visit(self.host(BaxterDriver::new(self.settings::<DriverConfig>()?)?)),
            LabNode::DemoLogger => {
                v.visit(self.host(DemoLogger::from_config(&self.settings::<DemoLoggerConfig>()?)?))
            }
            LabNode::Trainer => v.visit(self.host(Trainer::from_config(self.settings::<TrainerConfig>()?)?)),
            LabNode::PoseGenerator => {
                let cfg = self.settings::<GeneratorConfig>()?;
                cfg.check()?;
                v.visit(self.host(PoseGenerator::new(cfg)))
            }
            LabNode::Demonstrator => {
                v.visit(self.host(Demonstrator::new(self.settings::<SessionConfig>()?)?))
            }
            LabNode::SessionRecorder => {
                return Err(bad(
                    "session_recorder",
                    "not replayable: it publishes nothing but its heartbeat (its log is its output)",
                ))
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Config;
    impl NodeVisitor for Config {
        type Output = (Option<Value>, u64);
        fn visit<N: Node>(self, host: NodeHost<N>) -> Self::Output {
            (host.node().config(), host.seed())
        }
    }

    fn config_of<N: Node>(n: &N, seed: i64) -> lcmtypes::cdsp::NodeConfig {
        lcmtypes::cdsp::NodeConfig {
            utime: 0,
            node: n.name().into(),
            seed,
            heartbeat_us: 1_000_000,
            settings: n.config().unwrap().to_string(),
        }
    }

    #[test]
    fn every_replayable_node_is_rebuilt_with_the_settings_it_published() {
        let gen = PoseGenerator::new(GeneratorConfig { timeout_s: 12.5, ..GeneratorConfig::default() });
        let drv = BaxterDriver::new(DriverConfig::default()).unwrap();
        let trn = Trainer::from_config(TrainerConfig::default()).unwrap();
        let log =
            DemoLogger::from_config(&DemoLoggerConfig { arm: robot::Arm::Left, dataset: None }).unwrap();
        let dem = Demonstrator::new(SessionConfig::default()).unwrap();
        let cases = [
            (LabNode::PoseGenerator, config_of(&gen, 4)),
            (LabNode::BaxterDriver, config_of(&drv, 1)),
            (LabNode::Trainer, config_of(&trn, 2)),
            (LabNode::DemoLogger, config_of(&log, 3)),
            (LabNode::Demonstrator, config_of(&dem, 5)),
        ];
        for (node, cfg) in cases {
            let setup = NodeSetup::from_config(node, &cfg).unwrap();
            let (settings, seed) = setup.build(Config).unwrap();
            assert_eq!(settings.unwrap().to_string(), cfg.settings, "{node:?}");
            assert_eq!(seed, cfg.seed as u64);
        }
    }

    #[test]
    fn what_if_changes_are_checked() {
        let gen = PoseGenerator::new(GeneratorConfig::default());
        let mut s = NodeSetup::from_config(LabNode::PoseGenerator, &config_of(&gen, 4)).unwrap();
        s.set("timeout_s=3").unwrap();
        s.set("seed=9").unwrap();
        s.set("tol=[0.002,0.03]").unwrap();
        let (settings, seed) = s.build(Config).unwrap();
        let settings = settings.unwrap();
        assert_eq!((settings["timeout_s"].as_f64(), seed), (Some(3.0), 9));
        assert_eq!(settings["tol"], serde_json::json!([0.002, 0.03]));
        let e = s.set("horizon=1").unwrap_err().to_string();
        assert!(e.contains("no setting \"horizon\"") && e.contains("horizon_s"), "{e}");
        assert!(s.set("timeout_s").unwrap_err().to_string().contains("KEY=VALUE"));
        assert!(s.set("seed=-1").unwrap_err().to_string().contains("non-negative"));
        s.set("timeout_s=\"soon\"").unwrap();
        let e = s.build(Config).unwrap_err().to_string();
        assert!(e.contains("pose_generator's settings") && e.contains("invalid type"), "{e}");
        let other = config_of(&gen, 4);
        let e = NodeSetup::from_config(LabNode::Trainer, &other).unwrap_err().to_string();
        assert!(e.contains("pose_generator's"), "{e}");
    }
}
