//! Emulated lab hosts: N network namespaces joined by a bridge, as N machines on one switch, so
//! that tests (and `cdsp lab --hosts N`) can run a session over real multicast between "hosts".
//!
//! [`plan`] turns a [`TopologySpec`] into the `ip`/`nft` command lines (a pure function, unit
//! tested); [`Topology::create`] runs them and removes every namespace it made when it is dropped,
//! also when a step fails half-way. The layout for prefix `P`:
//! - `P-sw` holds the bridge `br0` (multicast snooping off: a plain switch floods multicast to
//!   every port, and so does a Linux bridge without an IGMP querier only until its memberships
//!   expire), and one port `pI` per host;
//! - `P-hI` (I = 1..N) has `lo` up and `eth0`, the other end of `pI`, with `10.76.0.I/24` and the
//!   route `224.0.0.0/4 dev eth0`, so LCM with `ttl=1` reaches every host;
//! - `--loss PCT`: in each host an nftables input chain drops that share of what arrives on
//!   `eth0` from other hosts (`numgen random mod 1000 < PCT×10`); each receiver loses each
//!   datagram independently, and traffic between the processes of one host is never dropped.
//! - `--delay MS` needs the kernel's `sch_netem` (`tc qdisc … netem delay`). nftables can drop
//!   packets but not hold them, so on a kernel without netem a delay cannot be emulated: the
//!   `tc` step fails and the topology is removed with an error that says so.
//!
//! ```no_run
//! use crate::cmd::netns::{Topology, TopologySpec};
//! let spec = TopologySpec { prefix: "cdsp".into(), hosts: 3, loss_pct: Some(3.0), delay_ms: None };
//! let topo = Topology::create(&spec)?; // cdsp-sw, cdsp-h1 … cdsp-h3
//! let mut trainer = topo.command(1, "trainer"); // `ip netns exec cdsp-h2 trainer`
//! # Ok::<(), crate::cmd::netns::NetnsError>(())
//! ```

use std::net::Ipv4Addr;
use std::process::{Command, Stdio};

/// What to build.
#[derive(Debug, Clone, PartialEq)]
pub struct TopologySpec {
    /// Namespace names start with `PREFIX-`.
    pub prefix: String,
    /// Number of hosts (1 to [`MAX_HOSTS`]).
    pub hosts: usize,
    /// Percent of datagrams each host drops on arrival from the link (0 to 100, 0.1 steps).
    pub loss_pct: Option<f64>,
    /// One-way delay added on each host's link (needs `sch_netem`).
    pub delay_ms: Option<u32>,
}

/// Hosts are numbered into one /24.
pub const MAX_HOSTS: usize = 250;
/// The hosts' /24: host I is `10.76.0.I`.
pub const SUBNET: [u8; 3] = [10, 76, 0];
/// The nftables table that makes the links lossy.
pub const NFT_TABLE: &str = "cdsp_link";

/// Errors of the topology helper.
#[derive(Debug, thiserror::Error)]
pub enum NetnsError {
    #[error("bad topology: {0}")]
    Spec(String),
    #[error("network namespace {0} already exists: a topology with this prefix is up, or was left by a killed run (remove it with `cdsp netns down --name {1}`)")]
    Exists(String, String),
    #[error("`{command}` failed: {stderr}{hint}")]
    Step { command: String, stderr: String, hint: String },
}

/// One host of a plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Host {
    /// Its namespace, `PREFIX-hI`.
    pub ns: String,
    /// Its interface on the link.
    pub iface: String,
    pub addr: Ipv4Addr,
}

/// One command of a plan; `creates` names the namespace it adds (for teardown).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Step {
    pub argv: Vec<String>,
    pub creates: Option<String>,
}

/// The command lines that build a topology, in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    pub switch: String,
    pub hosts: Vec<Host>,
    pub steps: Vec<Step>,
}

/// Checks a spec and lays out its commands.
pub fn plan(spec: &TopologySpec) -> Result<Plan, NetnsError> {
    let p = &spec.prefix;
    let bad = |m: String| Err(NetnsError::Spec(m));
    if p.is_empty() || p.len() > 40 || !p.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
        return bad(format!("--name {p:?}: use 1 to 40 letters, digits, '-' or '_'"));
    }
    if !(1..=MAX_HOSTS).contains(&spec.hosts) {
        return bad(format!("--hosts {}: from 1 to {MAX_HOSTS}", spec.hosts));
    }
    let permille = match spec.loss_pct {
        None => None,
        Some(l) if !(0.0..=100.0).contains(&l) || ((l * 10.0).round() - l * 10.0).abs() > 1e-9 => {
            return bad(format!("--loss {l}: a percentage from 0 to 100 in steps of 0.1"));
        }
        Some(l) => Some((l * 10.0).round() as u32),
    };
    let sw = format!("{p}-sw");
    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let run = |v: Vec<String>| Step { argv: v, creates: None };
    let mut steps = vec![
        Step { argv: s(&["ip", "netns", "add", &sw]), creates: Some(sw.clone()) },
        run(s(&["ip", "-n", &sw, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0"])),
        run(s(&["ip", "-n", &sw, "link", "set", "br0", "up"])),
    ];
    let mut hosts = Vec::new();
    for i in 1..=spec.hosts {
        let ns = format!("{p}-h{i}");
        let port = format!("p{i}");
        let addr = Ipv4Addr::new(SUBNET[0], SUBNET[1], SUBNET[2], i as u8);
        let cidr = format!("{addr}/24");
        let exec = |v: &[&str]| [s(&["ip", "netns", "exec", &ns]), s(v)].concat();
        steps.push(Step { argv: s(&["ip", "netns", "add", &ns]), creates: Some(ns.clone()) });
        steps.extend([
            run(s(&["ip", "-n", &ns, "link", "set", "lo", "up"])),
            run(s(&[
                "ip", "-n", &sw, "link", "add", &port, "type", "veth", "peer", "name", "eth0", "netns", &ns,
            ])),
            run(s(&["ip", "-n", &sw, "link", "set", &port, "master", "br0"])),
            run(s(&["ip", "-n", &sw, "link", "set", &port, "up"])),
            run(s(&["ip", "-n", &ns, "addr", "add", &cidr, "dev", "eth0"])),
            run(s(&["ip", "-n", &ns, "link", "set", "eth0", "up"])),
            run(s(&["ip", "-n", &ns, "route", "add", "224.0.0.0/4", "dev", "eth0"])),
        ]);
        if let Some(pm) = permille.filter(|&pm| pm > 0) {
            let chain = "{ type filter hook input priority 0; policy accept; }";
            let from = addr.to_string();
            let rule =
                ["iifname", "eth0", "ip", "saddr", "!=", &from, "numgen", "random", "mod", "1000", "<"];
            let pm = pm.to_string();
            steps.extend([
                run(exec(&["nft", "add", "table", "inet", NFT_TABLE])),
                run(exec(&["nft", "add", "chain", "inet", NFT_TABLE, "input", chain])),
                run(exec(
                    &[&["nft", "add", "rule", "inet", NFT_TABLE, "input"][..], &rule, &[&pm, "drop"]]
                        .concat(),
                )),
            ]);
        }
        if let Some(d) = spec.delay_ms {
            let d = format!("{d}ms");
            steps.push(run(exec(&["tc", "qdisc", "add", "dev", "eth0", "root", "netem", "delay", &d])));
        }
        hosts.push(Host { ns, iface: "eth0".into(), addr });
    }
    Ok(Plan { switch: sw, hosts, steps })
}

/// Runs plan steps; a trait so that tests can fail a step on purpose.
pub trait Runner {
    /// Runs one command line; `Err(stderr)` when it fails.
    fn run(&mut self, argv: &[String]) -> Result<(), String>;
    /// The processes inside namespace `ns` (`ip netns pids`).
    fn pids(&mut self, ns: &str) -> Vec<u32>;
}

/// Runs commands for real.
#[derive(Debug, Default)]
pub struct System;

impl Runner for System {
    fn run(&mut self, argv: &[String]) -> Result<(), String> {
        let out = Command::new(&argv[0])
            .args(&argv[1..])
            .stdin(Stdio::null())
            .output()
            .map_err(|e| format!("cannot run {}: {e}", argv[0]))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
        }
    }

    fn pids(&mut self, ns: &str) -> Vec<u32> {
        let child = Command::new("ip")
            .args(["netns", "pids", ns])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn();
        let Ok(child) = child else { return Vec::new() };
        // Asked from a thread inside `ns` (cdsp lab runs beside the driver), `ip` lists itself.
        let own = child.id();
        child
            .wait_with_output()
            .map(|o| {
                String::from_utf8_lossy(&o.stdout)
                    .split_whitespace()
                    .filter_map(|p| p.parse().ok())
                    .filter(|&p| p != own)
                    .collect()
            })
            .unwrap_or_default()
    }
}

/// A topology that exists; dropping it removes its namespaces (their links and rules go with them).
pub struct Topology<R: Runner = System> {
    plan: Plan,
    created: Vec<String>,
    runner: R,
}

impl Topology<System> {
    /// Builds `spec` with `ip` and `nft`; on any failure removes what it made and says why.
    pub fn create(spec: &TopologySpec) -> Result<Self, NetnsError> {
        let plan = plan(spec)?;
        let existing = list_namespaces();
        if let Some(ns) = names(&plan).into_iter().find(|n| existing.contains(n)) {
            return Err(NetnsError::Exists(ns, spec.prefix.clone()));
        }
        Topology::build(plan, System)
    }
}

impl<R: Runner> Topology<R> {
    /// Runs the steps of `plan` with `runner`.
    pub fn build(plan: Plan, runner: R) -> Result<Self, NetnsError> {
        let mut t = Topology { plan, created: Vec::new(), runner };
        let steps = t.plan.steps.clone();
        for step in &steps {
            if let Err(stderr) = t.runner.run(&step.argv) {
                let hint = hint(&step.argv, &stderr);
                let stderr = stderr.trim_end_matches('.').to_string();
                // `t` drops here and removes what was made.
                return Err(NetnsError::Step { command: step.argv.join(" "), stderr, hint });
            }
            t.created.extend(step.creates.clone());
        }
        Ok(t)
    }

    /// The hosts, in order (`hosts()[0]` is `PREFIX-h1`).
    pub fn hosts(&self) -> &[Host] {
        &self.plan.hosts
    }

    /// The namespace holding the bridge.
    pub fn switch(&self) -> &str {
        &self.plan.switch
    }

    /// `program` to be run inside host `index` (0-based): `ip netns exec PREFIX-hI program`.
    // How a launcher (`cdsp lab --hosts N`) starts a node on a host; the binary has no such
    // launcher yet, the unit tests use it.
    #[allow(dead_code)]
    pub fn command(&self, index: usize, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.plan.hosts[index].ns]).arg(program);
        c
    }

    /// Removes the namespaces now (also done on drop). Processes still inside keep their
    /// namespace alive without a name; their ids are returned so the caller can say so.
    pub fn teardown(&mut self) -> Vec<(String, Vec<u32>)> {
        let mut left = Vec::new();
        while let Some(ns) = self.created.pop() {
            let pids = self.runner.pids(&ns);
            if !pids.is_empty() {
                left.push((ns.clone(), pids));
            }
            let _ = self.runner.run(&["ip".into(), "netns".into(), "del".into(), ns]);
        }
        left
    }
}

impl<R: Runner> Drop for Topology<R> {
    fn drop(&mut self) {
        self.teardown();
    }
}

fn hint(argv: &[String], stderr: &str) -> String {
    if argv.iter().any(|a| a == "netem") {
        return ". --delay needs the kernel's sch_netem qdisc, which this kernel lacks (try `modprobe sch_netem`); \
                nftables can drop packets but not delay them, so without netem no delay can be emulated: \
                run without --delay (--loss works)"
            .into();
    }
    if stderr.contains("Operation not permitted") {
        return ". Network namespaces need root (CAP_NET_ADMIN)".into();
    }
    if argv.first().is_some_and(|a| a == "ip") && stderr.contains("No such file") {
        return ". Is iproute2 installed?".into();
    }
    String::new()
}

/// Every namespace a plan makes.
fn names(plan: &Plan) -> Vec<String> {
    plan.steps.iter().filter_map(|s| s.creates.clone()).collect()
}

/// Named network namespaces (`/run/netns`).
pub fn list_namespaces() -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir("/run/netns")
        .map(|d| d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// Whether `name` is one of the namespaces a topology with `prefix` makes.
pub fn is_topology_name(prefix: &str, name: &str) -> bool {
    let Some(rest) = name.strip_prefix(prefix).and_then(|r| r.strip_prefix('-')) else { return false };
    rest == "sw"
        || rest.strip_prefix('h').is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()))
}

/// Removes the namespaces of a topology named `prefix` (what a killed `cdsp netns up` left);
/// returns their names.
pub fn remove(prefix: &str) -> Result<Vec<String>, NetnsError> {
    let mut removed = Vec::new();
    for ns in list_namespaces().into_iter().filter(|n| is_topology_name(prefix, n)) {
        System.run(&["ip".into(), "netns".into(), "del".into(), ns.clone()]).map_err(|stderr| {
            NetnsError::Step { command: format!("ip netns del {ns}"), stderr, hint: String::new() }
        })?;
        removed.push(ns);
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(hosts: usize, loss: Option<f64>) -> TopologySpec {
        TopologySpec { prefix: "t".into(), hosts, loss_pct: loss, delay_ms: None }
    }

    fn lines(p: &Plan) -> Vec<String> {
        p.steps.iter().map(|s| s.argv.join(" ")).collect()
    }

    #[test]
    fn a_plan_joins_every_host_to_one_bridge_with_a_multicast_route() {
        let p = plan(&spec(2, None)).unwrap();
        assert_eq!(p.switch, "t-sw");
        assert_eq!(
            p.hosts.iter().map(|h| (h.ns.as_str(), h.addr.to_string())).collect::<Vec<_>>(),
            [("t-h1", "10.76.0.1".to_string()), ("t-h2", "10.76.0.2".to_string())]
        );
        let l = lines(&p);
        assert_eq!(l[0], "ip netns add t-sw");
        assert!(l.contains(&"ip -n t-sw link add br0 type bridge mcast_snooping 0".to_string()));
        assert!(l.contains(&"ip -n t-sw link add p2 type veth peer name eth0 netns t-h2".to_string()));
        assert!(l.contains(&"ip -n t-sw link set p2 master br0".to_string()));
        assert!(l.contains(&"ip -n t-h2 addr add 10.76.0.2/24 dev eth0".to_string()));
        assert!(l.contains(&"ip -n t-h1 route add 224.0.0.0/4 dev eth0".to_string()));
        assert!(!l.iter().any(|s| s.contains("nft") || s.contains("tc ")));
        assert_eq!(names(&p), ["t-sw", "t-h1", "t-h2"]);
        // A host's namespace exists before anything is put into it.
        let add_h2 = l.iter().position(|s| s == "ip netns add t-h2").unwrap();
        assert!(l.iter().position(|s| s.contains("netns t-h2")).unwrap() > add_h2);
    }

    #[test]
    fn loss_is_an_input_rule_per_host_that_spares_its_own_traffic() {
        let l = lines(&plan(&spec(3, Some(2.5))).unwrap());
        let rule = "ip netns exec t-h3 nft add rule inet cdsp_link input iifname eth0 ip saddr != 10.76.0.3 numgen random mod 1000 < 25 drop";
        assert!(l.contains(&rule.to_string()), "{l:#?}");
        assert_eq!(l.iter().filter(|s| s.contains("nft add rule")).count(), 3);
        assert!(!lines(&plan(&spec(3, Some(0.0))).unwrap()).iter().any(|s| s.contains("nft")));
    }

    #[test]
    fn bad_specs_are_refused_before_anything_runs() {
        for (s, why) in [
            (spec(0, None), "--hosts 0"),
            (spec(251, None), "--hosts 251"),
            (spec(2, Some(101.0)), "--loss 101"),
            (spec(2, Some(2.55)), "steps of 0.1"),
            (TopologySpec { prefix: "a/b".into(), ..spec(2, None) }, "--name \"a/b\""),
        ] {
            let e = plan(&s).unwrap_err().to_string();
            assert!(e.contains(why), "{e}");
        }
    }

    /// Records commands; fails the `fail_at`-th.
    struct Fake {
        log: std::rc::Rc<std::cell::RefCell<Vec<String>>>,
        fail_at: usize,
    }

    impl Runner for Fake {
        fn run(&mut self, argv: &[String]) -> Result<(), String> {
            let mut log = self.log.borrow_mut();
            log.push(argv.join(" "));
            if log.len() == self.fail_at {
                Err("Error: boom".into())
            } else {
                Ok(())
            }
        }

        fn pids(&mut self, _ns: &str) -> Vec<u32> {
            Vec::new()
        }
    }

    #[test]
    fn a_failing_step_removes_exactly_the_namespaces_made_so_far() {
        let p = plan(&TopologySpec { delay_ms: Some(10), ..spec(2, None) }).unwrap();
        let netem = p.steps.iter().position(|s| s.argv.contains(&"netem".to_string())).unwrap();
        let log = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
        let e = Topology::build(p.clone(), Fake { log: log.clone(), fail_at: netem + 1 }).err().unwrap();
        assert!(e.to_string().contains("sch_netem"), "{e}");
        let log = log.borrow();
        // The first host's delay failed: the switch and the first host are removed, newest first.
        assert_eq!(log[netem + 1..], ["ip netns del t-h1", "ip netns del t-sw"]);

        let log = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
        let t = Topology::build(p.clone(), Fake { log: log.clone(), fail_at: usize::MAX }).ok().unwrap();
        assert_eq!(
            t.command(1, "trainer").get_args().collect::<Vec<_>>(),
            ["netns", "exec", "t-h2", "trainer"]
        );
        drop(t);
        assert_eq!(
            log.borrow()[p.steps.len()..],
            ["ip netns del t-h2", "ip netns del t-h1", "ip netns del t-sw"]
        );
    }

    #[test]
    fn down_matches_only_a_topologys_names() {
        for n in ["lab-sw", "lab-h1", "lab-h12"] {
            assert!(is_topology_name("lab", n), "{n}");
        }
        for n in ["lab", "lab-h", "lab-hx", "lab2-h1", "labs-sw", "h1", "lab-h1-x"] {
            assert!(!is_topology_name("lab", n), "{n}");
        }
    }
}
