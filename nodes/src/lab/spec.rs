//! The session spec: one TOML file that describes a lab session.
//!
//! It says everything `cdsp lab` needs to start a session and every node needs to build itself:
//! the LCM URL, the session seed (every node's seed is derived from it by [`derive_seed`], the
//! one place that does), the tasks, demonstrations and trials, and for every node where it runs
//! (`host`: a machine name; `localhost` means wherever the command starting it runs), its
//! heartbeat period and its settings. A node's `settings` table is the node's own
//! configuration type ([`DriverConfig`], [`GeneratorConfig`], …), which the node also publishes
//! at start on its `CONFIG_<NODE>` channel; relative paths in it are relative to `out`.
//!
//! `cdsp lab --print-spec` prints the default spec (what `tools/lab` runs), `cdsp lab --spec FILE`
//! runs one, and every `cdsp lab` flag edits the spec it runs. `cdsp lab` writes the spec it ran,
//! with its port, to `OUT/session.toml`, and starts every node binary with `--spec` on it. Keys
//! that are left out take the default session's values; a misspelt key, a value of the wrong type
//! or an unknown task is refused with an error naming the key.
//!
//! ```
//! use nodes::lab::spec::SessionSpec;
//! use nodes::lab::registry::LabNode;
//! let spec = SessionSpec::from_toml("seed = 2\ntasks = [\"pouring\"]\n[lcm]\nport = 7700\n", "example").unwrap();
//! assert_eq!(spec.node_seed(LabNode::Trainer), 2002);
//! assert_eq!(spec.url().unwrap(), "udpm://239.255.76.67:7700?ttl=0&recv_buf_size=4194304");
//! let err = SessionSpec::from_toml("trails = 3\n", "example").unwrap_err();
//! assert!(err.to_string().starts_with("example: key `trails`: unknown field"), "{err}");
//! ```

use super::demo_logger::DemoLoggerConfig;
use super::demonstrator::SessionConfig;
use super::driver::DriverConfig;
use super::generator::GeneratorConfig;
use super::registry::LabNode;
use super::tasks;
use super::trainer::TrainerConfig;
use crate::runtime::delivery::DeliveryOptions;
use crate::shell::{Mode, ShellOptions};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Why a spec was refused: which file, which key, what is wrong.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The file could not be read.
    #[error("{origin}: cannot read the session spec: {source}")]
    Read {
        origin: String,
        #[source]
        source: std::io::Error,
    },
    /// A key is misspelt, of the wrong type, or has a value that cannot work.
    #[error("{origin}: key `{key}`: {problem}")]
    Key { origin: String, key: String, problem: String },
}

/// How the session's clock runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunMode {
    /// The driver owns a simulated clock that every node follows (deterministic, fast).
    #[default]
    Lockstep,
    /// Every node on the wall clock (`--realtime`, to watch with `lcm-spy`).
    Realtime,
}

/// The LCM transport of a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LcmSpec {
    /// Multicast group.
    pub group: String,
    /// UDP port; left out, `cdsp lab` derives one from its process id (and writes it into the
    /// `session.toml` it starts the nodes with). Lockstep acknowledgements use `port + 1`.
    pub port: Option<u16>,
    /// Multicast TTL: 0 keeps the traffic on this host, 1 reaches the LAN.
    pub ttl: u8,
    /// Kernel receive buffer asked for per socket (bytes).
    pub recv_buf_size: u64,
    /// Lockstep: the driver gives up when a follower is silent this long (s).
    pub ack_timeout_s: f64,
    /// Live: a reliable message not yet acknowledged by every subscriber is published again
    /// after this long (ms), the interval doubling up to 8 times this.
    pub resend_ms: u64,
    /// Live: publications of one reliable message in all before its publisher gives up.
    pub resend_tries: u32,
}

impl Default for LcmSpec {
    fn default() -> Self {
        Self {
            group: "239.255.76.67".into(),
            port: None,
            ttl: 0,
            recv_buf_size: 4_194_304,
            ack_timeout_s: 120.0,
            resend_ms: 200,
            resend_tries: 12,
        }
    }
}

/// One node of the session: where it runs, how it reports, its settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec<S> {
    /// The host the node runs on (`localhost`: the machine `cdsp lab` runs on).
    #[serde(default = "local")]
    pub host: String,
    /// Its RNG seed; left out, [`derive_seed`] of the session seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Heartbeat period (ms of node clock).
    #[serde(default = "heartbeat_ms")]
    pub heartbeat_ms: i64,
    /// The node's own settings.
    #[serde(default)]
    pub settings: S,
}

/// The host name that means "the machine the command runs on".
pub const LOCALHOST: &str = "localhost";

fn local() -> String {
    LOCALHOST.into()
}
fn heartbeat_ms() -> i64 {
    1000
}

impl<S: Default> Default for NodeSpec<S> {
    fn default() -> Self {
        Self { host: local(), seed: None, heartbeat_ms: heartbeat_ms(), settings: S::default() }
    }
}

/// A push of the arm during every trial (reactivity).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushSpec {
    /// When, from the trial's start (s).
    pub at_s: f64,
    /// Joint displacement (rad, s0 … w2).
    #[serde(default = "push_displacement")]
    pub displacement: [f64; 7],
}

/// The displacement `cdsp lab --push-at` applies: 0.15 rad on s0 and −0.15 on e1.
pub fn push_displacement() -> [f64; 7] {
    [0.15, 0.0, 0.0, -0.15, 0.0, 0.0, 0.0]
}

/// A goal moved during every trial (reactivity).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GoalChangeSpec {
    /// When, from the trial's start (s).
    pub at_s: f64,
    /// By how much (m, base frame).
    #[serde(default = "goal_offset")]
    pub offset: [f64; 3],
}

/// The offset `cdsp lab --goal-change-at` applies: 3 cm along y.
pub fn goal_offset() -> [f64; 3] {
    [0.0, 0.03, 0.0]
}

/// The demonstrator's settings in the spec (the session's tasks, demos, trials and seed are the
/// spec's own keys).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DemonstratorSpec {
    /// Where the trial results go (JSON).
    pub results: PathBuf,
    /// Success: final position error (m) and orientation error (rad).
    pub success_tol: (f64, f64),
    /// A trial fails if it has not converged after this long (s).
    pub trial_timeout_s: f64,
    /// Push the arm during every trial.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub push: Option<PushSpec>,
    /// Move the goal during every trial.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub goal_change: Option<GoalChangeSpec>,
    /// Block assembly's goal yaw (rad), if not the task's own (−0.5); 1.5707963267948966 is the
    /// earlier +π/2 turn.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub block_goal_yaw: Option<f64>,
}

impl Default for DemonstratorSpec {
    fn default() -> Self {
        let d = SessionConfig::default();
        Self {
            results: "trials.json".into(),
            success_tol: d.success_tol,
            trial_timeout_s: d.trial_timeout_s,
            push: None,
            goal_change: None,
            block_goal_yaw: None,
        }
    }
}

/// The session recorder's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderSpec {
    /// The log it writes.
    pub out: PathBuf,
}

impl Default for RecorderSpec {
    fn default() -> Self {
        Self { out: "session.recorded.lcmlog".into() }
    }
}

/// Every node of the session.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NodesSpec {
    pub baxter_driver: NodeSpec<DriverConfig>,
    pub demo_logger: NodeSpec<DemoLoggerConfig>,
    pub trainer: NodeSpec<TrainerConfig>,
    pub pose_generator: NodeSpec<GeneratorConfig>,
    pub demonstrator: NodeSpec<DemonstratorSpec>,
    /// Runs only with `record = true`.
    pub session_recorder: NodeSpec<RecorderSpec>,
}

/// A lab session. See the module docs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SessionSpec {
    /// The session seed: the demonstrator's and the learner's, and the root of every node seed.
    pub seed: u64,
    /// Tasks, in order (wire-insertion, block-assembly, pouring).
    pub tasks: Vec<String>,
    /// Demonstrations per task (the paper: 6).
    pub demos: usize,
    /// Trials per task (the paper: 50).
    pub trials: usize,
    /// Lockstep simulated time or the wall clock.
    pub mode: RunMode,
    /// Also run the session recorder.
    pub record: bool,
    /// Output directory; relative paths in node settings are relative to it.
    pub out: PathBuf,
    /// The LCM transport.
    pub lcm: LcmSpec,
    /// The nodes.
    pub nodes: NodesSpec,
}

impl Default for SessionSpec {
    fn default() -> Self {
        Self {
            seed: 1,
            tasks: tasks::all().iter().map(|t| t.name.to_string()).collect(),
            demos: 6,
            trials: 50,
            mode: RunMode::Lockstep,
            record: false,
            out: "out/lab".into(),
            lcm: LcmSpec::default(),
            nodes: NodesSpec::default(),
        }
    }
}

/// The seed of `node`'s RNG in a session seeded with `seed`: the demonstrator takes the session
/// seed itself (it is recorded in the report), every other node `seed · 1000 + k` with k its
/// place in [`LabNode::ALL`] (0 for the driver … 4 for the generator, the recorder 4 after
/// the demonstrator's unused 4).
pub fn derive_seed(seed: u64, node: LabNode) -> u64 {
    let k = match node {
        LabNode::Demonstrator => return seed,
        LabNode::BaxterDriver => 0,
        LabNode::DemoLogger => 1,
        LabNode::Trainer => 2,
        LabNode::PoseGenerator => 3,
        LabNode::SessionRecorder => 4,
    };
    seed.wrapping_mul(1000) + k
}

fn key_error(origin: &str, key: impl Into<String>, problem: impl Into<String>) -> SpecError {
    SpecError::Key { origin: origin.to_owned(), key: key.into(), problem: problem.into() }
}

impl SessionSpec {
    /// Parses and checks a spec; `origin` names it in errors (a file name).
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, SpecError> {
        let de = toml::Deserializer::new(text);
        let spec: SessionSpec = serde_path_to_error::deserialize(de).map_err(|e| {
            let key = e.path().to_string();
            let key = if key == "." { "(the file)".to_string() } else { key };
            let e = e.into_inner();
            let mut problem = e.message().trim_end().to_string();
            if let Some(span) = e.span() {
                let before = &text[..span.start.min(text.len())];
                let line = before.matches('\n').count() + 1;
                let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
                problem += &format!(" (line {line}, column {column})");
            }
            key_error(origin, key, problem)
        })?;
        spec.check(origin)?;
        Ok(spec)
    }

    /// Reads, parses and checks the spec in `path`.
    pub fn load(path: &Path) -> Result<Self, SpecError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|source| SpecError::Read { origin: origin.clone(), source })?;
        Self::from_toml(&text, &origin)
    }

    /// The spec as TOML, with a header listing every node's seed (what `--print-spec` prints).
    pub fn to_toml(&self) -> String {
        let mut s = String::from(
            "# A cdsp lab session (nodes::lab::spec). Run it with `cdsp lab --spec FILE`; keys left\n\
             # out take these values. Node seeds derive from `seed` (nodes::lab::spec::derive_seed):\n",
        );
        for n in LabNode::ALL {
            s += &format!("#   {} {}\n", n.name(), self.node_seed(n));
        }
        s += "# Set `seed` in a node's table to override its derived seed. Without `lcm.port`, cdsp lab\n\
              # derives a port from its process id.\n\n";
        s += &toml::to_string(self).expect("a session spec always serialises");
        s
    }

    /// Checks what the types alone cannot: known tasks, counts and periods in range, host names,
    /// a TTL that reaches every host.
    pub fn check(&self, origin: &str) -> Result<(), SpecError> {
        if self.tasks.is_empty() {
            return Err(key_error(origin, "tasks", format!("no task; tasks are: {}", tasks::names())));
        }
        for (i, t) in self.tasks.iter().enumerate() {
            if tasks::by_name(t).is_none() {
                return Err(key_error(
                    origin,
                    format!("tasks[{i}]"),
                    format!("unknown task {t:?}; tasks are: {}", tasks::names()),
                ));
            }
        }
        self.nodes
            .trainer
            .settings
            .check()
            .map_err(|e| key_error(origin, "nodes.trainer.settings", e.to_string()))?;
        self.nodes
            .pose_generator
            .settings
            .check()
            .map_err(|e| key_error(origin, "nodes.pose_generator.settings", e.to_string()))?;
        if self.demos < 2 {
            return Err(key_error(
                origin,
                "demos",
                format!("{} demonstrations; training needs at least 2", self.demos),
            ));
        }
        if self.trials == 0 {
            return Err(key_error(origin, "trials", "0 trials; give at least 1"));
        }
        if !(self.lcm.ack_timeout_s.is_finite() && self.lcm.ack_timeout_s > 0.0) {
            return Err(key_error(origin, "lcm.ack_timeout_s", "must be a positive number of seconds"));
        }
        if self.lcm.resend_ms == 0 || self.lcm.resend_ms > 60_000 {
            return Err(key_error(origin, "lcm.resend_ms", "must be 1 to 60000 ms"));
        }
        if self.lcm.resend_tries == 0 || self.lcm.resend_tries > 1000 {
            return Err(key_error(
                origin,
                "lcm.resend_tries",
                "must be 1 (send once, never re-send) to 1000",
            ));
        }
        for n in LabNode::ALL {
            let (host, heartbeat) = self.placement(n);
            if heartbeat <= 0 {
                return Err(key_error(
                    origin,
                    format!("nodes.{}.heartbeat_ms", n.name()),
                    format!("{heartbeat}; give a period of at least 1 ms"),
                ));
            }
            if host.is_empty()
                || !host.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
            {
                return Err(key_error(
                    origin,
                    format!("nodes.{}.host", n.name()),
                    format!("{host:?}: a host name is letters, digits, '-', '_' and '.'"),
                ));
            }
        }
        let hosts = self.hosts();
        if hosts.len() > 1 && self.lcm.ttl == 0 {
            return Err(key_error(
                origin,
                "lcm.ttl",
                format!(
                    "0 keeps LCM's traffic on one machine, but the nodes run on {}: set ttl = 1",
                    hosts.join(", ")
                ),
            ));
        }
        Ok(())
    }

    fn placement(&self, node: LabNode) -> (&str, i64) {
        let n = &self.nodes;
        match node {
            LabNode::BaxterDriver => (&n.baxter_driver.host, n.baxter_driver.heartbeat_ms),
            LabNode::DemoLogger => (&n.demo_logger.host, n.demo_logger.heartbeat_ms),
            LabNode::Trainer => (&n.trainer.host, n.trainer.heartbeat_ms),
            LabNode::PoseGenerator => (&n.pose_generator.host, n.pose_generator.heartbeat_ms),
            LabNode::Demonstrator => (&n.demonstrator.host, n.demonstrator.heartbeat_ms),
            LabNode::SessionRecorder => (&n.session_recorder.host, n.session_recorder.heartbeat_ms),
        }
    }

    fn seed_override(&self, node: LabNode) -> Option<u64> {
        let n = &self.nodes;
        match node {
            LabNode::BaxterDriver => n.baxter_driver.seed,
            LabNode::DemoLogger => n.demo_logger.seed,
            LabNode::Trainer => n.trainer.seed,
            LabNode::PoseGenerator => n.pose_generator.seed,
            LabNode::Demonstrator => n.demonstrator.seed,
            LabNode::SessionRecorder => n.session_recorder.seed,
        }
    }

    /// The seed of `node`: its table's `seed`, else [`derive_seed`] of the session seed.
    pub fn node_seed(&self, node: LabNode) -> u64 {
        self.seed_override(node).unwrap_or_else(|| derive_seed(self.seed, node))
    }

    /// The host `node` runs on.
    pub fn host(&self, node: LabNode) -> &str {
        self.placement(node).0
    }

    /// Places `node` on `host`.
    pub fn set_host(&mut self, node: LabNode, host: &str) {
        let n = &mut self.nodes;
        let h = match node {
            LabNode::BaxterDriver => &mut n.baxter_driver.host,
            LabNode::DemoLogger => &mut n.demo_logger.host,
            LabNode::Trainer => &mut n.trainer.host,
            LabNode::PoseGenerator => &mut n.pose_generator.host,
            LabNode::Demonstrator => &mut n.demonstrator.host,
            LabNode::SessionRecorder => &mut n.session_recorder.host,
        };
        *h = host.to_owned();
    }

    /// The distinct hosts the session's nodes ([`SessionSpec::nodes`]) run on, sorted.
    pub fn hosts(&self) -> Vec<String> {
        let set: std::collections::BTreeSet<&str> = self.nodes().into_iter().map(|n| self.host(n)).collect();
        set.into_iter().map(str::to_owned).collect()
    }

    /// Whether every node runs on `localhost` (the machine `cdsp lab` runs on).
    pub fn all_local(&self) -> bool {
        self.nodes().into_iter().all(|n| self.host(n) == LOCALHOST)
    }

    /// The nodes that run on `host` (those on `localhost` too, which is every machine), in start
    /// order.
    pub fn nodes_on(&self, host: &str) -> Vec<LabNode> {
        self.nodes()
            .into_iter()
            .filter(|&n| matches!(self.host(n), h if h == host || h == LOCALHOST))
            .collect()
    }

    /// Where `lcm-logger` records the session: beside the driver.
    pub fn logger_host(&self) -> &str {
        self.host(LabNode::BaxterDriver)
    }

    /// The session's udpm URL (needs `lcm.port`).
    pub fn url(&self) -> Result<String, SpecError> {
        let port = self.lcm.port.ok_or_else(|| {
            key_error(
                "the session spec",
                "lcm.port",
                "no port: set one (cdsp lab picks one when it starts the session)",
            )
        })?;
        let l = &self.lcm;
        Ok(format!("udpm://{}:{port}?ttl={}&recv_buf_size={}", l.group, l.ttl, l.recv_buf_size))
    }

    /// The nodes of the session, in the order `cdsp lab` starts them (the driver last).
    pub fn nodes(&self) -> Vec<LabNode> {
        let mut v = vec![LabNode::DemoLogger, LabNode::Trainer, LabNode::PoseGenerator];
        if self.record {
            v.push(LabNode::SessionRecorder);
        }
        v.extend([LabNode::Demonstrator, LabNode::BaxterDriver]);
        v
    }

    /// The lockstep followers the driver waits for.
    pub fn followers(&self) -> Vec<String> {
        let mut v: Vec<String> =
            ["demo_logger", "trainer", "pose_generator", "demonstrator"].map(String::from).to_vec();
        if self.record {
            v.push(LabNode::SessionRecorder.name().into());
        }
        v
    }

    fn path(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.out.join(p)
        }
    }

    /// Where the demonstrator's progress line goes in lockstep (`cdsp lab` shows it).
    pub fn status_file(&self) -> PathBuf {
        self.node_status_file(LabNode::Demonstrator)
    }

    /// Where `node`'s latest heartbeat status goes in lockstep (`OUT/logs/<node>.status`): a
    /// supervisor, or a test, follows a node's progress without joining the session URL.
    pub fn node_status_file(&self, node: LabNode) -> PathBuf {
        self.out.join("logs").join(format!("{}.status", node.name()))
    }

    /// Where `node` keeps what it needs to resume after a restart within this session
    /// (`OUT/state/<node>`: the trainer's journal of accepted requests, the generator's start
    /// marker). Not part of the node's settings: a replayed node keeps no state. `cdsp lab`
    /// empties `OUT/state` when a session starts.
    pub fn state_dir(&self, node: LabNode) -> PathBuf {
        self.out.join("state").join(node.name())
    }

    /// How `node`'s live executor acknowledges and re-sends the reliable channels
    /// ([`registry::delivery_options`] for this session's nodes, the schedule of `lcm`).
    pub fn delivery_options(&self, node: LabNode) -> DeliveryOptions {
        let mut d = super::registry::delivery_options(node, &self.nodes());
        d.first_resend_us = self.lcm.resend_ms as i64 * 1000;
        d.max_interval_us = d.first_resend_us * 8;
        d.max_tries = self.lcm.resend_tries;
        d
    }

    /// Where live nodes keep their delivery counts (`OUT/logs/delivery/<node>-<pid>.json`, one
    /// file per process, so a restarted node's counts add to its predecessor's).
    pub fn delivery_dir(&self) -> PathBuf {
        self.out.join("logs").join("delivery")
    }

    /// How `node`'s binary runs it: URL, seed, executor, heartbeat.
    pub fn shell_options(&self, node: LabNode) -> Result<ShellOptions, SpecError> {
        let lockstep = self.mode == RunMode::Lockstep;
        let mode = match (lockstep, node) {
            (false, _) => Mode::Live,
            (true, LabNode::BaxterDriver) => {
                Mode::Master { followers: self.followers(), max_ticks: i64::MAX, realtime: false }
            }
            (true, _) => Mode::Follower,
        };
        let (_, heartbeat) = self.placement(node);
        Ok(ShellOptions {
            url: self.url()?,
            seed: self.node_seed(node),
            mode,
            heartbeat_us: heartbeat * 1000,
            ack_timeout: Duration::from_secs_f64(self.lcm.ack_timeout_s),
            status_file: (lockstep && node != LabNode::BaxterDriver).then(|| self.node_status_file(node)),
            delivery: (!lockstep).then(|| self.delivery_options(node)),
            delivery_report: (!lockstep)
                .then(|| self.delivery_dir().join(format!("{}-{}.json", node.name(), std::process::id()))),
            ..ShellOptions::default()
        })
    }

    /// The driver's settings; its test channels on in lockstep sessions and in sessions that
    /// push the arm (or when its table says so).
    pub fn driver_config(&self) -> DriverConfig {
        let mut c = self.nodes.baxter_driver.settings.clone();
        c.test_channels |= self.mode == RunMode::Lockstep || self.nodes.demonstrator.settings.push.is_some();
        c
    }

    /// The demo logger's settings, its dataset under `out`.
    pub fn demo_logger_config(&self) -> DemoLoggerConfig {
        let s = &self.nodes.demo_logger.settings;
        DemoLoggerConfig { arm: s.arm, dataset: s.dataset.as_deref().map(|p| self.path(p)) }
    }

    /// The trainer's settings, its directories under `out`.
    pub fn trainer_config(&self) -> TrainerConfig {
        let s = &self.nodes.trainer.settings;
        TrainerConfig {
            models: s.models.as_deref().map(|p| self.path(p)),
            dataset: s.dataset.as_deref().map(|p| self.path(p)),
            tasks: s.tasks.clone(),
            demo_store: s.demo_store.as_deref().map(|p| self.path(p)),
        }
    }

    /// The generator's settings.
    pub fn generator_config(&self) -> GeneratorConfig {
        self.nodes.pose_generator.settings.clone()
    }

    /// The demonstrator's settings: the session's tasks, demos, trials and seed, its report
    /// under `out`.
    pub fn session_config(&self) -> SessionConfig {
        let s = &self.nodes.demonstrator.settings;
        SessionConfig {
            tasks: self.tasks.clone(),
            demos_per_task: self.demos,
            trials: self.trials,
            success_tol: s.success_tol,
            trial_timeout_s: s.trial_timeout_s,
            report: Some(self.path(&s.results)),
            push: s.push.as_ref().map(|p| (p.at_s, p.displacement)),
            goal_change: s.goal_change.as_ref().map(|g| (g.at_s, g.offset)),
            seed: self.seed,
            block_goal_yaw: s.block_goal_yaw,
        }
    }

    /// The log the session recorder writes.
    pub fn recorder_out(&self) -> PathBuf {
        self.path(&self.nodes.session_recorder.settings.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        SessionSpec::from_toml(text, "s.toml").unwrap_err().to_string()
    }

    #[test]
    fn the_printed_default_reads_back_as_the_default() {
        let d = SessionSpec::default();
        let text = d.to_toml();
        assert_eq!(SessionSpec::from_toml(&text, "printed").unwrap(), d);
        assert!(text.contains("#   trainer 1002\n") && text.contains("#   demonstrator 1\n"), "{text}");
        assert!(text.contains("[nodes.pose_generator.settings]"), "{text}");
        // An empty file is the default session too.
        assert_eq!(SessionSpec::from_toml("", "empty").unwrap(), d);
    }

    #[test]
    fn seeds_are_derived_in_one_place_as_cdsp_lab_always_did() {
        let s = SessionSpec { seed: 7, ..SessionSpec::default() };
        let seeds: Vec<u64> = LabNode::ALL.iter().map(|n| s.node_seed(*n)).collect();
        assert_eq!(seeds, vec![7000, 7001, 7002, 7003, 7, 7004]);
        let o = SessionSpec::from_toml("seed = 7\n[nodes.trainer]\nseed = 99\n", "o").unwrap();
        assert_eq!((o.node_seed(LabNode::Trainer), o.node_seed(LabNode::PoseGenerator)), (99, 7003));
    }

    #[test]
    fn a_misspelt_key_is_refused_with_its_path() {
        let e = err("[nodes.trainer.settings]\nmodel = \"m\"\n");
        assert!(e.starts_with("s.toml: key `nodes.trainer.settings.model`: unknown field `model`"), "{e}");
        let e = err("[lcm]\nprot = 7000\n");
        assert!(e.contains("key `lcm.prot`") && e.contains("unknown field `prot`"), "{e}");
    }

    #[test]
    fn a_wrong_type_is_refused_with_its_path() {
        let e = err("trials = \"many\"\n");
        assert!(e.starts_with("s.toml: key `trials`: invalid type: string \"many\""), "{e}");
        let e = err("[nodes.pose_generator.settings]\ntimeout_s = [1]\n");
        assert!(e.contains("key `nodes.pose_generator.settings.timeout_s`: invalid type"), "{e}");
        let e = err("mode = \"fast\"\n");
        assert!(e.contains("key `mode`: unknown variant `fast`"), "{e}");
        let e = err("[nodes.demo_logger.settings]\narm = \"middle\"\n");
        assert!(e.contains("key `nodes.demo_logger.settings.arm`: unknown variant `middle`"), "{e}");
    }

    #[test]
    fn bad_values_are_refused_with_their_key() {
        let e = err("tasks = [\"pouring\", \"juggling\"]\n");
        assert!(
            e.starts_with("s.toml: key `tasks[1]`: unknown task \"juggling\"; tasks are: wire-insertion"),
            "{e}"
        );
        assert!(err("demos = 1\n").contains("key `demos`: 1 demonstrations"));
        assert!(err("trials = 0\n").contains("key `trials`"));
        let e = err("[nodes.trainer.settings]\ntasks = [\"../up\"]\ndataset = \"d\"\n");
        assert!(e.contains("key `nodes.trainer.settings`: task \"../up\""), "{e}");
        let e = err("[nodes.trainer.settings]\ndataset = \"d\"\n");
        assert!(e.contains("no tasks to load"), "{e}");
        let e = err("[nodes.pose_generator.settings]\narm = \"le/ft\"\n");
        assert!(e.contains("key `nodes.pose_generator.settings`: arm \"le/ft\""), "{e}");
        let e = err("[nodes.pose_generator.settings]\nreference_step_s = 0.0\n");
        assert!(
            e.contains("key `nodes.pose_generator.settings`: generator setting reference_step_s = 0"),
            "{e}"
        );
        assert!(e.contains("must be a positive number"), "{e}");
        let e = err("[nodes.pose_generator.settings]\nsubsteps = 0\n");
        assert!(e.contains("substeps = 0") && e.contains("at least 1"), "{e}");
        assert!(err("[nodes.trainer]\nheartbeat_ms = 0\n").contains("key `nodes.trainer.heartbeat_ms`"));
        assert!(err("[nodes.trainer]\nhost = \"lab pc\"\n").contains("key `nodes.trainer.host`: \"lab pc\""));
        let e = err("[nodes.trainer]\nhost = \"lab-pc-2\"\n");
        assert!(e.contains("key `lcm.ttl`: 0 keeps") && e.contains("lab-pc-2, localhost"), "{e}");
        let e = err("seed = 1\nseed = 2\n");
        assert!(
            e.contains("key `(the file)`: duplicate key `seed`") && e.contains("(line 2, column 1)"),
            "{e}"
        );
    }

    #[test]
    fn placement_names_the_nodes_of_each_host() {
        let text = "record = true\n[lcm]\nttl = 1\n[nodes.trainer]\nhost = \"ws\"\n[nodes.pose_generator]\nhost = \"gen\"\n";
        let s = SessionSpec::from_toml(text, "p").unwrap();
        assert_eq!(s.hosts(), ["gen", "localhost", "ws"]);
        assert!(!s.all_local() && SessionSpec::default().all_local());
        assert_eq!(
            s.nodes_on("ws"),
            [
                LabNode::DemoLogger,
                LabNode::Trainer,
                LabNode::SessionRecorder,
                LabNode::Demonstrator,
                LabNode::BaxterDriver
            ]
        );
        assert_eq!(
            s.nodes_on("gen")[..3],
            [LabNode::DemoLogger, LabNode::PoseGenerator, LabNode::SessionRecorder]
        );
        assert_eq!(s.logger_host(), "localhost");
        let mut t = s.clone();
        t.set_host(LabNode::Trainer, "gen");
        assert_eq!(t.hosts(), ["gen", "localhost"]);
        assert_eq!(SessionSpec::from_toml(&s.to_toml(), "again").unwrap(), s);
    }

    #[test]
    fn node_settings_resolve_under_out() {
        let mut s = SessionSpec { out: "/data/s1".into(), record: true, ..SessionSpec::default() };
        s.lcm.port = Some(7000);
        assert_eq!(s.trainer_config().models.unwrap(), Path::new("/data/s1/models"));
        assert_eq!(s.demo_logger_config().dataset.unwrap(), Path::new("/data/s1/demos"));
        assert_eq!(s.session_config().report.unwrap(), Path::new("/data/s1/trials.json"));
        assert_eq!(s.recorder_out(), Path::new("/data/s1/session.recorded.lcmlog"));
        let o = s.shell_options(LabNode::BaxterDriver).unwrap();
        assert!(matches!(o.mode, Mode::Master { ref followers, .. } if followers.len() == 5));
        assert_eq!((o.seed, o.heartbeat_us), (1000, 1_000_000));
        let d = s.shell_options(LabNode::Demonstrator).unwrap();
        assert_eq!(d.status_file.unwrap(), Path::new("/data/s1/logs/demonstrator.status"));
        assert!(SessionSpec::default().url().is_err(), "no port, no URL");
    }
}
