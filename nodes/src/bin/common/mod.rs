// Shared by every node binary (included with #[path]): the common command-line options.

use nodes::lab::registry::LabNode;
use nodes::lab::spec::SessionSpec;
use nodes::runtime::Node;
use nodes::shell::{Mode, ShellOptions};
use std::path::PathBuf;

#[derive(clap::Args, Debug, Clone)]
pub struct Common {
    /// Take the node's settings, seed, URL and executor from this session spec (what `cdsp lab`
    /// does: see `cdsp lab --print-spec`); the node's other options are then not used.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    /// LCM URL, e.g. udpm://239.255.76.67:7667?ttl=1 on a lab LAN (default: $LCM_DEFAULT_URL,
    /// else LCM's default).
    #[arg(long, env = "LCM_DEFAULT_URL", default_value = "")]
    pub lcm_url: String,
    /// Seed of the node's random choices.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Follow the driver's simulated clock (lockstep) instead of the wall clock.
    #[arg(long)]
    pub lockstep: bool,
    /// Heartbeat period in ms.
    #[arg(long, default_value_t = 1000)]
    pub heartbeat_ms: i64,
    /// Lockstep: the LCM URL of the followers' acknowledgements (default: the session URL's port
    /// + 1 for udpm; "" puts them on the session URL). Every node of a session must agree.
    #[arg(long)]
    pub ack_url: Option<String>,
    /// Lockstep follower: keep the node's latest heartbeat status in this file.
    #[arg(long)]
    pub status_file: Option<PathBuf>,
    /// Live mode: record what the node was fed (with the clock it saw) to this LCM log.
    #[arg(long)]
    pub record_inputs: Option<PathBuf>,
    /// Live mode: record what the node published to this LCM log.
    #[arg(long)]
    pub record_outputs: Option<PathBuf>,
}

impl Common {
    pub fn shell(&self, mode_if_lockstep: Mode) -> ShellOptions {
        ShellOptions {
            url: self.lcm_url.clone(),
            seed: self.seed,
            mode: if self.lockstep { mode_if_lockstep } else { Mode::Live },
            heartbeat_us: self.heartbeat_ms.max(1) * 1000,
            record_inputs: self.record_inputs.clone(),
            record_outputs: self.record_outputs.clone(),
            ack_url: self.ack_url.clone(),
            status_file: self.status_file.clone(),
            ..ShellOptions::default()
        }
    }
}

/// If `--spec` was given: builds `node` from the spec with `build` and runs it as the spec says,
/// returning `Some` when done; `None` without `--spec` (the caller uses its flags).
pub fn run_from_spec<N: Node>(
    common: &Common,
    node: LabNode,
    build: impl FnOnce(&SessionSpec) -> Result<N, nodes::NodeError>,
) -> anyhow::Result<Option<()>> {
    let Some(path) = &common.spec else { return Ok(None) };
    let spec = SessionSpec::load(path)?;
    let opts = spec.shell_options(node)?;
    nodes::shell::run(build(&spec)?, &opts)?;
    Ok(Some(()))
}

pub fn init_logging() {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .try_init();
}
