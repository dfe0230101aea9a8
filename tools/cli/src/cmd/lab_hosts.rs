//! Where `cdsp lab` starts each node: on this machine (the spec's nodes whose `host` is this
//! machine or `localhost`), or spread over emulated hosts (`--hosts N`: network namespaces of
//! [`super::netns`], created here and removed when the session ends).
//!
//! The default spread over N emulated hosts, used when every node of the spec is on `localhost`:
//! the driver, the demonstrator, the session recorder and `lcm-logger` on host 1 (the robot's
//! PC), the trainer on host 2 (a workstation), the generator and the demo logger on host 3; with
//! fewer hosts the later groups share the last one. A spec that names its own hosts keeps them:
//! its distinct host names, sorted, become hosts 1, 2, … (`localhost` nodes go to host 1).
//!
//! ```
//! # use crate::cmd::lab_hosts::default_host;
//! use nodes::lab::registry::LabNode;
//! assert_eq!(default_host(LabNode::Trainer, 3), 1);
//! assert_eq!(default_host(LabNode::PoseGenerator, 2), 1);
//! ```

use super::netns::{Topology, TopologySpec};
use anyhow::{bail, Context as _};
use nodes::lab::registry::LabNode;
use nodes::lab::spec::{SessionSpec, LOCALHOST};
use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::process::Command;

/// The 0-based emulated host of `node` in the default spread over `hosts` hosts.
pub fn default_host(node: LabNode, hosts: usize) -> usize {
    let group = match node {
        LabNode::BaxterDriver | LabNode::Demonstrator | LabNode::SessionRecorder => 0,
        LabNode::Trainer => 1,
        LabNode::PoseGenerator | LabNode::DemoLogger => 2,
    };
    group.min(hosts.max(1) - 1)
}

/// Where the nodes started by this command run.
pub struct Placement {
    /// The nodes to start here, in start order (the driver last).
    pub nodes: Vec<LabNode>,
    /// Whether `lcm-logger` (beside the driver) runs here.
    pub logger: bool,
    /// Spec host name → its namespace, with `--hosts`.
    namespaces: BTreeMap<String, String>,
    /// The emulated hosts; dropping it removes them.
    topology: Option<Topology>,
}

impl Placement {
    /// The spec's nodes on this machine: those on `here` or on `localhost` (every node when the
    /// spec places all of them on `localhost`).
    pub fn local(spec: &SessionSpec, here: &str) -> Self {
        let nodes = spec.nodes_on(here);
        let logger = nodes.contains(&LabNode::BaxterDriver);
        Self { nodes, logger, namespaces: BTreeMap::new(), topology: None }
    }

    /// Every node of `spec` over `hosts` emulated hosts named `prefix-h1` …: places the nodes
    /// (the default spread, or the spec's own hosts), raises the TTL to 1 so that multicast
    /// crosses the bridge, and creates the namespaces.
    pub fn emulated(
        spec: &mut SessionSpec,
        hosts: usize,
        prefix: &str,
        loss_pct: Option<f64>,
        delay_ms: Option<u32>,
    ) -> anyhow::Result<Self> {
        let topo = TopologySpec { prefix: prefix.into(), hosts, loss_pct, delay_ms };
        super::netns::plan(&topo)?;
        let ns = |i: usize| format!("{prefix}-h{}", i + 1);
        let all = LabNode::ALL;
        if spec.all_local() {
            for n in all {
                spec.set_host(n, &ns(default_host(n, hosts)));
            }
        } else {
            let named: Vec<String> = spec.hosts().into_iter().filter(|h| h != LOCALHOST).collect();
            if named.len() > hosts {
                bail!(
                    "the spec places nodes on {} hosts ({}), more than --hosts {hosts}",
                    named.len(),
                    named.join(", ")
                );
            }
            for n in all {
                let i = named.iter().position(|h| h == spec.host(n)).unwrap_or(0);
                spec.set_host(n, &ns(i));
            }
        }
        spec.lcm.ttl = spec.lcm.ttl.max(1);
        spec.check("cdsp lab --hosts")?;
        let topology = Topology::create(&topo)?;
        let namespaces = topology.hosts().iter().map(|h| (h.ns.clone(), h.ns.clone())).collect();
        Ok(Self { nodes: spec.nodes(), logger: true, namespaces, topology: Some(topology) })
    }

    /// The namespace `host` is emulated in, if any.
    pub fn namespace(&self, host: &str) -> Option<&str> {
        self.namespaces.get(host).map(String::as_str)
    }

    /// `program` to run on `host`: as is here, through `ip netns exec NS` on an emulated host
    /// (which execs the program, so the child's command line is the program's own).
    pub fn command(&self, host: &str, program: impl AsRef<OsStr>) -> Command {
        match self.namespace(host) {
            None => Command::new(program),
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
        }
    }

    /// One line per emulated host: its namespace, address and nodes.
    pub fn describe(&self, spec: &SessionSpec) -> Vec<String> {
        let Some(t) = &self.topology else { return Vec::new() };
        t.hosts()
            .iter()
            .map(|h| {
                let mut on: Vec<&str> =
                    self.nodes.iter().filter(|&&n| spec.host(n) == h.ns).map(|n| n.name()).collect();
                if spec.logger_host() == h.ns {
                    on.push("lcm-logger");
                }
                format!("{} ({}): {}", h.ns, h.addr, on.join(", "))
            })
            .collect()
    }

    /// Removes the emulated hosts now (also done on drop) and says which still held processes.
    pub fn teardown(&mut self) {
        if let Some(t) = &mut self.topology {
            // This process entered the driver's host (enter_namespace): not a leftover.
            let me = std::process::id();
            for (ns, mut pids) in t.teardown() {
                pids.retain(|&p| p != me);
                if !pids.is_empty() {
                    let named: Vec<String> = pids
                        .iter()
                        .map(|p| {
                            let comm = std::fs::read_to_string(format!("/proc/{p}/comm")).unwrap_or_default();
                            format!("{p} ({})", comm.trim())
                        })
                        .collect();
                    eprintln!("cdsp lab: {ns} removed while processes {} still ran in it", named.join(", "));
                }
            }
        }
    }
}

/// Moves the calling thread (and the threads it starts later) into the network namespace `ns`,
/// so that the LCM this process opens is on that emulated host.
pub fn enter_namespace(ns: &str) -> anyhow::Result<()> {
    let path = format!("/run/netns/{ns}");
    let f = std::fs::File::open(&path).with_context(|| format!("opening {path}"))?;
    use std::os::fd::AsRawFd;
    // SAFETY: setns on an open namespace file descriptor; it changes only this thread's namespace.
    let r = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
    if r != 0 {
        bail!("cannot enter network namespace {ns}: {}", std::io::Error::last_os_error());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_spread_puts_the_groups_on_hosts_1_2_3() {
        let on = |h: usize| {
            LabNode::ALL
                .into_iter()
                .filter(|&n| default_host(n, 3) == h)
                .map(|n| n.name())
                .collect::<Vec<_>>()
        };
        assert_eq!(on(0), ["baxter_driver", "demonstrator", "session_recorder"]);
        assert_eq!(on(1), ["trainer"]);
        assert_eq!(on(2), ["demo_logger", "pose_generator"]);
        assert!(LabNode::ALL.into_iter().all(|n| default_host(n, 1) == 0));
        assert_eq!(default_host(LabNode::DemoLogger, 2), 1);
        assert_eq!(default_host(LabNode::DemoLogger, 5), 2);
    }

    #[test]
    fn local_placement_starts_this_machines_nodes() {
        let mut s = SessionSpec::default();
        assert_eq!(Placement::local(&s, "pc1").nodes, s.nodes());
        s.lcm.ttl = 1;
        s.set_host(LabNode::Trainer, "ws");
        s.set_host(LabNode::BaxterDriver, "robot");
        let p = Placement::local(&s, "ws");
        assert!(p.nodes.contains(&LabNode::Trainer) && !p.nodes.contains(&LabNode::BaxterDriver));
        assert!(!p.logger);
        let r = Placement::local(&s, "robot");
        assert!(r.logger && !r.nodes.contains(&LabNode::Trainer));
        assert_eq!(r.command("robot", "x").get_program(), "x");
    }
}
