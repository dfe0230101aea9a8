//! `cdsp netns up --hosts N [--loss PCT] [--delay MS] [--name PREFIX]`: builds the emulated hosts
//! of [`super::netns`] and keeps them until Ctrl-C, SIGTERM or SIGHUP, then removes them;
//! `cdsp netns down [--name PREFIX]` removes what a killed `up` left behind.
//!
//! The termination signals are blocked before anything is created and waited for with
//! `sigwait`, so an interrupt during the set-up lets the current `ip` command finish and the
//! teardown then runs; `up` prints `ready` on its own line once every host exists.
//!
//! ```text
//! $ cdsp netns up --hosts 3 --loss 3 --name lab &
//! $ ip netns exec lab-h2 cdsp doctor --lcm-url 'udpm://239.255.76.67:7667?ttl=1'
//! $ kill %1          # or: cdsp netns down --name lab
//! ```

use super::netns::{self, Topology, TopologySpec};

#[derive(clap::Subcommand, Debug)]
pub enum NetnsCommand {
    /// Create N hosts (namespaces PREFIX-h1..PREFIX-hN on one bridge) until interrupted.
    Up {
        /// Number of hosts.
        #[arg(long)]
        hosts: usize,
        /// Percent of datagrams each host drops on arrival from another host (0.1 steps).
        #[arg(long)]
        loss: Option<f64>,
        /// One-way delay per link in ms (needs the kernel's sch_netem).
        #[arg(long)]
        delay: Option<u32>,
        /// Prefix of the namespace names.
        #[arg(long, default_value = "cdsp")]
        name: String,
    },
    /// Remove the namespaces of a topology (PREFIX-sw, PREFIX-hI).
    Down {
        /// Prefix of the namespace names.
        #[arg(long, default_value = "cdsp")]
        name: String,
    },
}

pub fn run(c: NetnsCommand) -> anyhow::Result<()> {
    match c {
        NetnsCommand::Up { hosts, loss, delay, name } => {
            let spec = TopologySpec { prefix: name, hosts, loss_pct: loss, delay_ms: delay };
            netns::plan(&spec)?;
            let signals = TerminationSignals::block()?;
            let mut topo = Topology::create(&spec)?;
            print_up(&topo, &spec);
            let sig = signals.wait();
            eprintln!("cdsp netns: signal {sig}, removing the namespaces");
            for (ns, pids) in topo.teardown() {
                eprintln!(
                    "cdsp netns: {ns} removed, but processes {pids:?} still run in it (it lives on without a name until they exit)"
                );
            }
            Ok(())
        }
        NetnsCommand::Down { name } => {
            let removed = netns::remove(&name)?;
            if removed.is_empty() {
                println!("cdsp netns: no namespaces named {name}-sw or {name}-hN");
            } else {
                println!("cdsp netns: removed {}", removed.join(", "));
            }
            Ok(())
        }
    }
}

fn print_up(topo: &Topology, spec: &TopologySpec) {
    let loss = match spec.loss_pct {
        Some(l) if l > 0.0 => format!("{l}% loss on arrival at every host"),
        _ => "no loss".into(),
    };
    let delay = spec.delay_ms.map_or(String::new(), |d| format!(", {d} ms delay"));
    println!("cdsp netns: {} hosts on bridge br0 in {}, {loss}{delay}", topo.hosts().len(), topo.switch());
    for h in topo.hosts() {
        println!("  {:<16} {} {}/24", h.ns, h.iface, h.addr);
    }
    let first = &topo.hosts()[0].ns;
    println!("run on a host: ip netns exec {first} COMMAND; LCM between hosts needs ttl=1 in the URL");
    println!("ready: Ctrl-C, SIGTERM or SIGHUP removes the namespaces");
}

/// SIGINT, SIGTERM and SIGHUP blocked in this thread (and the children it starts) until waited for.
struct TerminationSignals {
    set: libc::sigset_t,
}

impl TerminationSignals {
    fn block() -> anyhow::Result<Self> {
        // SAFETY: sigset_t is initialised by sigemptyset before use; pthread_sigmask only reads it.
        unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            for s in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
                libc::sigaddset(&mut set, s);
            }
            let r = libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            anyhow::ensure!(r == 0, "pthread_sigmask failed: {}", std::io::Error::from_raw_os_error(r));
            Ok(Self { set })
        }
    }

    /// Blocks until one of the signals arrives; returns its name.
    fn wait(&self) -> &'static str {
        let mut sig: libc::c_int = 0;
        // SAFETY: set was initialised in block(); sig is a live int.
        while unsafe { libc::sigwait(&self.set, &mut sig) } != 0 {}
        match sig {
            libc::SIGINT => "SIGINT",
            libc::SIGTERM => "SIGTERM",
            _ => "SIGHUP",
        }
    }
}
