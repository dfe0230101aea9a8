//! `cdsp lab`: the main job, the paper's Sect. 5.3 experiment end to end on the emulated Baxter.
//!
//! Starts every node as its own process over LCM udpm on loopback (a port of its own), records
//! every channel with `lcm-logger` into `DIR/session.lcmlog` (whose first event after the logger's
//! probe is this build's type catalog on `CDSP_TYPE_CATALOG`), and lets the simulated demonstrator
//! run the session: demonstrations, training, then the trials of each task. By default the driver
//! owns a lockstep simulated clock (as fast as the machine runs, deterministic); `--realtime`
//! runs every node live against the wall clock (watch it with `lcm-spy`).
//!
//! `lcm-logger` 1.3.1 keeps LCM's default 30-message subscription queue, so on a busy host it
//! used to drop messages whenever it was descheduled (5–40 of ~4,000 in some runs). It is started
//! with `liblcm_queue_shim.so` (crate `tools/lcm-queue-shim`, built next to `cdsp`) preloaded,
//! which raises that queue to 2^20 messages (`nodes::lcm::logger::logger_command`); without the shim `cdsp lab` refuses to start. So
//! `session.lcmlog` holds every message, and in lockstep two runs of one seed log the same
//! payloads on every channel. With `--record` a lockstep session recorder node also writes every
//! lab channel into `DIR/session.recorded.lcmlog`, stamped with simulated time (the driver waits
//! for it every tick). Afterwards it writes `DIR/report.json`, `DIR/report.md` and, per task,
//! `DIR/plots/<task>_3d.svg` (demonstrations against reproductions, the paper's Fig. 10) and
//! `DIR/plots/<task>_quaternion.svg` (Fig. 11). Node logs go to `DIR/logs/<node>.log`.
//!
//! A session is a spec (`nodes::lab::spec`): `--print-spec` prints the default one (what
//! `tools/lab` runs), `--spec FILE` runs another, and every other flag edits the spec it runs.
//! `cdsp lab` writes the spec it ran, with its port, to `DIR/session.toml` and starts every node
//! binary with `--spec DIR/session.toml`, so the nodes take their settings and seeds from it.
//!
//! A trainer, demo logger or generator that dies during the session is started again
//! ([`super::lab_supervise`]) and resumes it; `report.json` then says what the restarts cost.

use super::lab_hosts::Placement;
use super::lab_supervise::{restart_costs, Supervised, MAX_RESTARTS};
use anyhow::{bail, Context as _};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::demonstrator::{summarize, TaskReport};
use nodes::lab::registry::{self, LabNode};
use nodes::lab::spec::{self, GoalChangeSpec, PushSpec, RunMode, SessionSpec};
use nodes::lcm::Lcm;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct LabArgs {
    /// Run the session this spec describes (TOML, see --print-spec); the flags below edit it.
    #[arg(long)]
    pub spec: Option<PathBuf>,
    /// Print the spec that would run (the default one, or --spec FILE, with the flags applied)
    /// and exit.
    #[arg(long)]
    pub print_spec: bool,
    /// Tasks to run [spec default: wire-insertion,block-assembly,pouring].
    #[arg(long, value_delimiter = ',')]
    pub tasks: Option<Vec<String>>,
    /// Trials per task [spec default: 50, as the paper].
    #[arg(long)]
    pub trials: Option<usize>,
    /// Demonstrations per task [spec default: 6, as the paper].
    #[arg(long)]
    pub demos: Option<usize>,
    /// Seed of every random choice [spec default: 1].
    #[arg(long)]
    pub seed: Option<u64>,
    /// Output directory [spec default: out/lab].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Run every node live against the wall clock instead of lockstep simulated time.
    #[arg(long)]
    pub realtime: bool,
    /// UDP multicast port of this session (default: derived from the process id).
    #[arg(long)]
    pub port: Option<u16>,
    /// Push the arm this many seconds into every trial (reactivity).
    #[arg(long)]
    pub push_at: Option<f64>,
    /// Move the goal 3 cm this many seconds into every trial (reactivity).
    #[arg(long)]
    pub goal_change_at: Option<f64>,
    /// Also run the lockstep session recorder (DIR/session.recorded.lcmlog, stamped with simulated
    /// time; costs about a third more wall time).
    #[arg(long)]
    pub record: bool,
    /// Spread the session over N emulated hosts: network namespaces joined by a bridge, created
    /// for the session and removed after it (needs root and iproute2). The placement is the
    /// spec's hosts, or the default spread (cmd::lab_hosts).
    #[arg(long)]
    pub hosts: Option<usize>,
    /// With --hosts: percent of datagrams every host drops on arrival from another host.
    #[arg(long, requires = "hosts")]
    pub loss: Option<f64>,
    /// With --hosts: one-way delay on every link in ms (needs the kernel's sch_netem).
    #[arg(long, requires = "hosts")]
    pub delay: Option<u32>,
    /// With --hosts: the namespaces are PREFIX-sw, PREFIX-h1, … [default: lab<port>].
    #[arg(long, requires = "hosts")]
    pub netns_prefix: Option<String>,
    /// This machine's name among the spec's `host` keys: only the nodes placed here (and on
    /// `localhost`) start [default: the machine's hostname].
    #[arg(long)]
    pub here: Option<String>,
    /// Write the session as systemd units, one per node and host, into DIR and exit (the spec
    /// needs a port: --port or lcm.port).
    #[arg(long)]
    pub systemd: Option<PathBuf>,
}

impl LabArgs {
    /// The spec to run: `--spec FILE` or the default, edited by the flags, checked.
    pub fn spec(&self) -> anyhow::Result<SessionSpec> {
        let (mut s, origin) = match &self.spec {
            Some(p) => (SessionSpec::load(p)?, p.display().to_string()),
            None => (SessionSpec::default(), "cdsp lab".to_string()),
        };
        if let Some(t) = &self.tasks {
            s.tasks = t.clone();
        }
        if let Some(n) = self.trials {
            s.trials = n;
        }
        if let Some(n) = self.demos {
            s.demos = n;
        }
        if let Some(n) = self.seed {
            s.seed = n;
        }
        if let Some(o) = &self.out {
            s.out = o.clone();
        }
        if self.realtime {
            s.mode = RunMode::Realtime;
        }
        if let Some(p) = self.port {
            s.lcm.port = Some(p);
        }
        let dem = &mut s.nodes.demonstrator.settings;
        if let Some(t) = self.push_at {
            dem.push = Some(PushSpec { at_s: t, displacement: spec::push_displacement() });
        }
        if let Some(t) = self.goal_change_at {
            dem.goal_change = Some(GoalChangeSpec { at_s: t, offset: spec::goal_offset() });
        }
        if self.record {
            s.record = true;
        }
        s.check(&origin)?;
        Ok(s)
    }
}

pub(crate) struct Proc {
    pub(crate) name: String,
    pub(crate) child: Child,
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            // SAFETY: kill(2) on our own child.
            unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
            let end = Instant::now() + Duration::from_secs(3);
            while Instant::now() < end {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn spawn(mut cmd: Command, name: &str, logs: &Path) -> anyhow::Result<Proc> {
    spawn_logging(&mut cmd, name, logs, false)
}

/// Starts `cmd` with its stderr into `logs/<name>.log` (appended to, for a restart).
pub(crate) fn spawn_logging(
    cmd: &mut Command,
    name: &str,
    logs: &Path,
    append: bool,
) -> anyhow::Result<Proc> {
    let path = logs.join(format!("{name}.log"));
    let log = if append {
        use std::io::Write as _;
        let mut f = std::fs::OpenOptions::new().append(true).create(true).open(&path)?;
        writeln!(f, "--- cdsp lab: {name} restarted ---")?;
        f
    } else {
        std::fs::File::create(&path)?
    };
    let child = cmd
        .stdout(Stdio::null())
        .stderr(log)
        .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
        .spawn()
        .with_context(|| format!("starting {name}"))?;
    Ok(Proc { name: name.into(), child })
}

/// The machine's host name (what `--here` defaults to).
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let r = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    if r != 0 {
        return "localhost".into();
    }
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..end]).into_owned()
}

static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_interrupt(_: libc::c_int) {
    INTERRUPTED.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// Ctrl-C and SIGTERM end the session through the normal path, so the nodes are stopped and
/// the emulated hosts removed.
fn catch_interrupts() {
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_interrupt as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_interrupt as *const () as libc::sighandler_t);
    }
}

pub fn run(a: LabArgs) -> anyhow::Result<()> {
    let mut spec = a.spec()?;
    if a.print_spec {
        print!("{}", spec.to_toml());
        return Ok(());
    }
    let realtime = spec.mode == RunMode::Realtime;
    let wall0 = Instant::now();
    let exe = std::env::current_exe().context("locating the cdsp binary")?;
    let bin_dir = exe.parent().context("cdsp has no parent directory")?.to_path_buf();
    if let Some(dir) = &a.systemd {
        for f in super::lab_systemd::write(&spec, dir, &bin_dir)? {
            println!("{}", f.display());
        }
        return Ok(());
    }
    for node in LabNode::ALL {
        if !bin_dir.join(node.name()).exists() {
            bail!(
                "node binary {} is missing: build it with `cargo build --release --workspace` (tools/lab does)",
                bin_dir.join(node.name()).display()
            );
        }
    }
    let port = spec.lcm.port.unwrap_or(20_000 + (std::process::id() % 20_000) as u16);
    spec.lcm.port = Some(port);
    catch_interrupts();
    // Declared before the nodes so that it is dropped (the namespaces removed) after them.
    let mut placement = match a.hosts {
        Some(n) => {
            let prefix = a.netns_prefix.clone().unwrap_or_else(|| format!("lab{port}"));
            Placement::emulated(&mut spec, n, &prefix, a.loss, a.delay)?
        }
        None => Placement::local(&spec, &a.here.clone().unwrap_or_else(hostname)),
    };
    if placement.nodes.is_empty() {
        bail!(
            "no node of the spec is placed on this machine ({}); the spec's hosts are {} (--here NAME says which this is)",
            a.here.clone().unwrap_or_else(hostname),
            spec.hosts().join(", ")
        );
    }
    let out = spec.out.clone();
    let logs = out.join("logs");
    for d in [&out, &logs] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    // A fresh session: old demos/models/results would be mixed in.
    let session = spec.session_config();
    let results = session.report.clone().context("the demonstrator writes no results")?;
    let demos_dir = spec.demo_logger_config().dataset;
    let models_dir = spec.trainer_config().models;
    let store = spec.trainer_config().demo_store;
    let state = Some(out.join("state"));
    let delivery = Some(spec.delivery_dir());
    for d in [demos_dir.clone(), models_dir.clone(), store, Some(out.join("plots")), state, delivery]
        .into_iter()
        .flatten()
    {
        let _ = std::fs::remove_dir_all(d);
    }
    let status_file = spec.status_file();
    for f in [&results, &status_file, &spec.recorder_out()] {
        let _ = std::fs::remove_file(f);
    }
    let url = spec.url()?;
    let spec_file = out.join("session.toml");
    std::fs::write(&spec_file, spec.to_toml()).with_context(|| format!("writing {}", spec_file.display()))?;
    eprintln!(
        "cdsp lab: tasks {:?}, {} demos and {} trials each, seed {}, {} on {url}",
        spec.tasks,
        spec.demos,
        spec.trials,
        spec.seed,
        if realtime { "live (wall clock)" } else { "lockstep simulated time" }
    );
    for line in placement.describe(&spec) {
        eprintln!("  {line}");
    }

    // 1. The logger first (beside the driver), and wait until it records. lcm-logger 1.3.1
    // keeps LCM's default 30-message subscription queue and would drop messages whenever it is
    // descheduled; the preloaded queue shim raises it (nodes::lcm::logger). Without the shim we
    // refuse to start.
    let log_path = out.join("session.lcmlog");
    let mut logger = None;
    let mut lcm = None;
    if placement.logger {
        let _ = std::fs::remove_file(&log_path);
        let shim = nodes::lcm::logger::find_queue_shim(&bin_dir)?;
        let plain = nodes::lcm::logger::logger_command(&url, &log_path, &shim);
        let mut cmd = placement.command(spec.logger_host(), plain.get_program());
        cmd.args(plain.get_args());
        for (k, v) in plain.get_envs() {
            if let Some(v) = v {
                cmd.env(k, v);
            }
        }
        let child = cmd
            .stdout(Stdio::null())
            .spawn()
            .context("starting lcm-logger (apt-get install liblcm-bin; tools/lab installs it)")?;
        logger = Some(Proc { name: "lcm-logger".into(), child });
        // This process talks on the logger's host.
        if let Some(ns) = placement.namespace(spec.logger_host()) {
            super::lab_hosts::enter_namespace(ns)?;
        }
        let l = Arc::new(Lcm::new(&url)?);
        let probe = cdsp::Heartbeat {
            node: "cdsp_lab".into(),
            status: "probing lcm-logger".into(),
            ..Default::default()
        };
        let probe = registry::LCM_LOGGER_PROBE.encode(&probe)?;
        let t = Instant::now();
        while std::fs::metadata(&log_path).map(|m| m.len() == 0).unwrap_or(true) {
            // In LCM's reserved namespace: how many probes get recorded depends on start-up
            // timing, and `cdsp log diff` leaves LCM's channels out by rule
            // (cmd::log_filter::is_lcm_reserved).
            l.publish(registry::LCM_LOGGER_PROBE.name(), &probe)?;
            std::thread::sleep(Duration::from_millis(50));
            if t.elapsed() > Duration::from_secs(15) {
                bail!("lcm-logger recorded nothing within 15 s on {url}: is multicast routable? (ip route add 224.0.0.0/4 dev lo)");
            }
        }
        // The definitions of every type, before any node runs, so the log describes itself (no
        // node subscribes to this channel, and the lockstep driver, not started yet, never
        // counts it). Stamped 0 in lockstep, the session's start, so two runs log the same bytes.
        let catalog_utime = if a.realtime { nodes::runtime::live::wall_utime() } else { 0 };
        l.publish(lcmtypes::catalog::CHANNEL, &lcmtypes::catalog::this_build_bytes(catalog_utime))?;
        lcm = Some(l);
    }

    // 2. The nodes, each with the spec; the driver (the lockstep master) last.
    let mut procs = Vec::new();
    let mut driver = None;
    let node_command = |node: LabNode| {
        let mut cmd = placement.command(spec.host(node), bin_dir.join(node.name()));
        cmd.arg("--spec").arg(&spec_file);
        cmd
    };
    for &node in &placement.nodes {
        let p = spawn(node_command(node), node.name(), &logs)?;
        if node == LabNode::BaxterDriver {
            driver = Some(p);
        } else {
            procs.push(Supervised::new(node, p));
        }
    }
    let Some(mut driver) = driver else {
        // Another machine runs the driver: supervise this machine's nodes until they end.
        eprintln!("cdsp lab: the driver runs on {}; waiting for this machine's nodes", spec.logger_host());
        for p in procs.iter_mut() {
            let s = p.proc.child.wait()?;
            if !s.success() {
                bail!(
                    "node {} exited with {s}; see {}",
                    p.proc.name,
                    logs.join(format!("{}.log", p.proc.name)).display()
                );
            }
        }
        return Ok(());
    };

    // 3. Watch the demonstrator's heartbeat while the session runs. In lockstep it is read from
    // the status file the demonstrator keeps: joining the session URL would make this process one
    // more socket that every datagram of the session wakes.
    let status = Arc::new(Mutex::new(String::from("starting")));
    if realtime {
        let st = status.clone();
        lcm.as_ref().context("the driver runs here, so does the logger")?.subscribe(
            "HEARTBEAT_DEMONSTRATOR",
            move |m| {
                if let Ok(h) = cdsp::Heartbeat::decode(&m.data) {
                    *st.lock().unwrap() = nodes::runtime::heartbeat_line(&h);
                }
            },
        )?;
    }
    let bar = indicatif::ProgressBar::new_spinner();
    bar.enable_steady_tick(Duration::from_millis(200));
    let driver_status = loop {
        if INTERRUPTED.load(std::sync::atomic::Ordering::SeqCst) {
            bar.finish_and_clear();
            bail!(
                "interrupted: the nodes are stopped{}",
                if a.hosts.is_some() { " and the emulated hosts removed" } else { "" }
            );
        }
        if let (true, Some(lcm)) = (realtime, &lcm) {
            lcm.handle_timeout(Duration::from_millis(100))?;
        } else {
            std::thread::sleep(Duration::from_millis(100));
            if let Ok(s) = std::fs::read_to_string(&status_file) {
                *status.lock().unwrap() = s.trim().to_string();
            }
        }
        bar.set_message(status.lock().unwrap().clone());
        if let Some(s) = driver.child.try_wait()? {
            break s;
        }
        for p in procs.iter_mut() {
            if p.finished {
                continue;
            }
            if let Some(s) = p.proc.child.try_wait()? {
                // A live driver refuses SESSION_END (anyone on the group could send it): when
                // the demonstrator is done, the supervisor stops the driver itself.
                if realtime && s.success() && p.node == LabNode::Demonstrator {
                    // SAFETY: kill(2) on our own child; SIGTERM stops a node cleanly.
                    unsafe { libc::kill(driver.child.id() as i32, libc::SIGTERM) };
                }
                if s.success() {
                    p.finished = true;
                } else if p.may_restart() {
                    bar.println(format!(
                        "cdsp lab: {} exited with {s}; restarting it ({} of at most {MAX_RESTARTS})",
                        p.proc.name,
                        p.restarts + 1
                    ));
                    p.restart(spawn_logging(&mut node_command(p.node), p.node.name(), &logs, true)?);
                } else {
                    bar.finish_and_clear();
                    bail!(
                        "node {} exited with {s}{}; see {}",
                        p.proc.name,
                        p.gave_up(),
                        logs.join(format!("{}.log", p.proc.name)).display()
                    );
                }
            }
        }
    };
    bar.finish_and_clear();
    if !driver_status.success() {
        bail!("baxter_driver exited with {driver_status}; see {}", logs.join("baxter_driver.log").display());
    }
    // Followers end with the session in lockstep; live nodes are stopped.
    let end = Instant::now() + Duration::from_secs(10);
    while procs.iter_mut().any(|p| matches!(p.proc.child.try_wait(), Ok(None)))
        && Instant::now() < end
        && !realtime
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let restarts: BTreeMap<LabNode, u32> = procs.iter().map(|p| (p.node, p.restarts)).collect();
    drop(procs);
    std::thread::sleep(Duration::from_millis(300));
    if let Some(logger) = &mut logger {
        // SAFETY: kill(2) on our own child: SIGINT makes lcm-logger flush and close the log.
        unsafe { libc::kill(logger.child.id() as i32, libc::SIGINT) };
        let _ = logger.child.wait();
    }
    placement.teardown();

    // 4. The report.
    let text = std::fs::read_to_string(&results).with_context(|| {
        format!(
            "the demonstrator wrote no results ({}); see {}",
            results.display(),
            logs.join("demonstrator.log").display()
        )
    })?;
    let raw: serde_json::Value = serde_json::from_str(&text)?;
    let reports: Vec<TaskReport> = raw["tasks"]
        .as_array()
        .context("results without tasks")?
        .iter()
        .map(task_report_from_json)
        .collect::<anyhow::Result<_>>()?;
    let wall = wall0.elapsed().as_secs_f64();
    // What was re-sent: in lockstep, the repairs in lcm-logger's log of the session URL; live,
    // the counts each node's acknowledged delivery kept.
    let delivery = if realtime { Some(delivery_counts(&spec.delivery_dir())?) } else { None };
    let resent = match &delivery {
        Some(d) => d.resent.clone(),
        None if logger.is_some() => resent_counts(&log_path)?,
        None => BTreeMap::new(),
    };
    let mut report = serde_json::json!({
        "seed": spec.seed,
        "mode": if realtime { "realtime" } else { "lockstep" },
        "tasks": reports.iter().map(summarize).collect::<Vec<_>>(),
        "resent": resent,
        "wall_seconds": wall,
    });
    // Only a session with a restart (or a lost recording) says what it cost: a session without
    // one reports exactly what it always did.
    if let Some(d) = delivery.as_ref().filter(|d| !d.unacknowledged.is_empty()) {
        report["unacknowledged"] = serde_json::json!(d.unacknowledged);
    }
    let journal = spec.state_dir(LabNode::Trainer).join(nodes::lab::journal::JOURNAL_FILE);
    let costs = restart_costs(&restarts, &raw["restart_costs"], &journal);
    if !costs.is_empty() {
        report["restarts"] = serde_json::json!(costs);
    }
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&report)?)?;
    let md = report_md(&report, &spec);
    std::fs::write(out.join("report.md"), &md)?;
    let (demos_dir, models_dir) = (demos_dir.unwrap_or_default(), models_dir.unwrap_or_default());
    if let Err(e) = super::lab_plots::plot_all(&out.join("plots"), &models_dir, &demos_dir, &spec.tasks) {
        eprintln!("warning: plots not written: {e:#}");
    }
    println!("{md}");
    eprintln!(
        "cdsp lab: {wall:.1} s; report in {}, LCM log in {}",
        out.join("report.md").display(),
        log_path.display()
    );
    Ok(())
}

/// Messages re-sent per channel in the session logged at `log` (repairs' messages, repeated
/// clocks under `SIM_CLOCK`; nodes::runtime::lockstep::repair).
fn resent_counts(log: &Path) -> anyhow::Result<BTreeMap<String, u64>> {
    let events = nodes::lcm::eventlog::EventLog::open(log)?.read_all()?;
    Ok(nodes::runtime::lockstep::repair::session_stream(events).resent)
}

/// What the live nodes' acknowledged delivery did, summed over their delivery files
/// (`nodes::runtime::live::DeliveryReport`, one per process).
#[derive(Debug, Default)]
struct DeliveryCounts {
    /// Copies re-sent, per channel.
    resent: BTreeMap<String, u64>,
    /// Messages given up (a subscriber never acknowledged), per channel.
    unacknowledged: BTreeMap<String, u64>,
}

fn delivery_counts(dir: &Path) -> anyhow::Result<DeliveryCounts> {
    let mut out = DeliveryCounts::default();
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(out) };
    let mut files: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
    files.sort();
    for f in files.iter().filter(|f| f.extension().is_some_and(|e| e == "json")) {
        let text = std::fs::read_to_string(f).with_context(|| format!("reading {}", f.display()))?;
        let r: nodes::runtime::live::DeliveryReport =
            serde_json::from_str(&text).with_context(|| format!("{}: not a delivery report", f.display()))?;
        for (ch, c) in r.channels {
            for (n, map) in [(c.resent, &mut out.resent), (c.unacknowledged, &mut out.unacknowledged)] {
                if n > 0 {
                    *map.entry(ch.clone()).or_default() += n;
                }
            }
        }
    }
    Ok(out)
}

fn task_report_from_json(v: &serde_json::Value) -> anyhow::Result<TaskReport> {
    let results = v["results"]
        .as_array()
        .context("task without results")?
        .iter()
        .map(|r| {
            let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
            let arr = |k: &str| -> [f64; 7] { std::array::from_fn(|i| r[k][i].as_f64().unwrap_or(f64::NAN)) };
            nodes::lab::demonstrator::TrialResult {
                trial: r["trial"].as_u64().unwrap_or(0) as usize,
                success: r["success"].as_bool().unwrap_or(false),
                final_pos_err_mm: f("final_pos_err_mm"),
                final_ori_err_deg: f("final_ori_err_deg"),
                time_to_converge_s: f("time_to_converge_s"),
                joint_limit_hit: r["joint_limit_hit"].as_bool().unwrap_or(false),
                max_detour_mm: f("max_detour_mm"),
                out_of_reach_states: r["out_of_reach_states"].as_u64().unwrap_or(0) as usize,
                reason: r["reason"].as_str().unwrap_or("").into(),
                start: arr("start"),
                target: arr("target"),
            }
        })
        .collect();
    Ok(TaskReport {
        name: v["name"].as_str().unwrap_or("").into(),
        demos: v["demos"].as_u64().unwrap_or(0) as usize,
        model_hash: v["model_hash"].as_str().unwrap_or("").into(),
        training_message: v["training_message"].as_str().unwrap_or("").into(),
        results,
    })
}

fn report_md(r: &serde_json::Value, a: &SessionSpec) -> String {
    let paper = |name: &str| match name {
        "wire-insertion" => "42/50",
        "block-assembly" => "44/50",
        "pouring" => "47/50",
        _ => "–",
    };
    let mut s = String::new();
    s += "# CDSP lab session\n\n";
    s += &format!(
        "`cdsp lab --tasks {} --demos {} --trials {} --seed {}{}`: {} mode, {:.1} s wall clock.\n\
         A trial succeeds when the gripper ends within 3.5 mm and 2° of the target pose within the time limit, \
         with no joint-limit hit.\n\n",
        a.tasks.join(","),
        a.demos,
        a.trials,
        a.seed,
        if a.mode == RunMode::Realtime { " --realtime" } else { "" },
        r["mode"].as_str().unwrap_or(""),
        r["wall_seconds"].as_f64().unwrap_or(0.0)
    );
    s += "| task | successes (emulated Baxter) | paper (real Baxter) | final pos. err. mean / max (mm) | final ori. err. mean / max (°) | mean time to converge (s) | joint-limit hits | detours > 5 cm (largest, mm) | model |\n";
    s += "|---|---|---|---|---|---|---|---|---|\n";
    let f = |v: &serde_json::Value| v.as_f64().map_or("–".to_string(), |x| format!("{x:.3}"));
    for t in r["tasks"].as_array().into_iter().flatten() {
        let name = t["name"].as_str().unwrap_or("");
        s += &format!(
            "| {name} | {}/{} | {} | {} / {} | {} / {} | {} | {} | {} ({}) | `{}` |\n",
            t["successes"],
            t["trials"],
            paper(name),
            f(&t["final_pos_err_mm"]["mean"]),
            f(&t["final_pos_err_mm"]["max"]),
            f(&t["final_ori_err_deg"]["mean"]),
            f(&t["final_ori_err_deg"]["max"]),
            f(&t["mean_time_to_converge_s"]),
            t["joint_limit_hits"],
            t["trials_with_detour_over_50mm"],
            t["max_detour_mm"].as_f64().map_or("–".to_string(), |x| format!("{x:.0}")),
            t["model_hash"].as_str().unwrap_or("").chars().take(12).collect::<String>()
        );
    }
    if !a.all_local() {
        s += "\nPlacement: ";
        s += &LabNode::ALL
            .iter()
            .filter(|n| a.nodes().contains(n))
            .map(|&n| format!("{} on {}", n.name(), a.host(n)))
            .collect::<Vec<_>>()
            .join(", ");
        s += &format!(", lcm-logger on {}.\n", a.logger_host());
    }
    if let Some(resent) = r["resent"].as_object().filter(|m| !m.is_empty()) {
        s += "\nRe-sent over lossy links (messages per channel; SIM_CLOCK: repeated clocks): ";
        s += &resent.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ");
        s += ".\n";
    }
    if let Some(lost) = r["unacknowledged"].as_object().filter(|m| !m.is_empty()) {
        s += "\nNever acknowledged (a subscriber did not answer; see the nodes' logs): ";
        s += &lost.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ");
        s += ".\n";
    }
    let restarts = super::lab_supervise::describe(&r["restarts"]);
    if !restarts.is_empty() {
        s += "\nRestarted nodes and what it cost:\n\n";
        s += &restarts.join("\n");
        s += "\n";
    }
    let fails: Vec<String> = r["tasks"]
        .as_array()
        .into_iter()
        .flatten()
        .flat_map(|t| {
            let name = t["name"].as_str().unwrap_or("").to_string();
            t["failures"].as_array().cloned().unwrap_or_default().into_iter().map(move |f| {
                format!("- {name} trial {}: {}", f["trial"], f["reason"].as_str().unwrap_or(""))
            })
        })
        .collect();
    if !fails.is_empty() {
        s += "\nFailed trials:\n\n";
        s += &fails.join("\n");
        s += "\n";
    }
    s
}
