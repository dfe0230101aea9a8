//! `cdsp lab`: the main job, the paper's Sect. 5.3 experiment end to end on the emulated Baxter.
//!
//! Starts every node as its own process over LCM udpm on loopback (a port of its own), records
//! every channel with `lcm-logger` into `DIR/session.lcmlog`, and lets the simulated demonstrator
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

use anyhow::{bail, Context as _};
use lcmtypes::{cdsp, LcmMessage};
use nodes::lab::demonstrator::{summarize, TaskReport};
use nodes::lcm::Lcm;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct LabArgs {
    /// Tasks to run (wire-insertion, block-assembly, pouring).
    #[arg(long, value_delimiter = ',', default_value = "wire-insertion,block-assembly,pouring")]
    pub tasks: Vec<String>,
    /// Trials per task (the paper: 50).
    #[arg(long, default_value_t = 50)]
    pub trials: u32,
    /// Demonstrations per task (the paper: 6).
    #[arg(long, default_value_t = 6)]
    pub demos: u32,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output directory.
    #[arg(long, default_value = "out/lab")]
    pub out: PathBuf,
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
}

const FOLLOWERS: [&str; 4] = ["demo_logger", "trainer", "pose_generator", "demonstrator"];

struct Proc {
    name: String,
    child: Child,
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

fn spawn(bin_dir: &Path, name: &str, args: &[String], logs: &Path) -> anyhow::Result<Proc> {
    let exe = bin_dir.join(name);
    if !exe.exists() {
        bail!(
            "node binary {} is missing: build it with `cargo build --release --workspace` (tools/lab does)",
            exe.display()
        );
    }
    let log = std::fs::File::create(logs.join(format!("{name}.log")))?;
    let child = Command::new(&exe)
        .args(args)
        .stdout(Stdio::null())
        .stderr(log)
        .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    Ok(Proc { name: name.into(), child })
}

pub fn run(a: LabArgs) -> anyhow::Result<()> {
    for t in &a.tasks {
        if nodes::lab::tasks::by_name(t).is_none() {
            bail!("unknown task {t:?}; tasks are: {}", nodes::lab::tasks::names());
        }
    }
    if a.trials == 0 || a.demos < 2 {
        bail!("--trials must be at least 1 and --demos at least 2 (got {} and {})", a.trials, a.demos);
    }
    let wall0 = Instant::now();
    let exe = std::env::current_exe().context("locating the cdsp binary")?;
    let bin_dir = exe.parent().context("cdsp has no parent directory")?.to_path_buf();
    let out = a.out.clone();
    let logs = out.join("logs");
    for d in [&out, &logs] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    // A fresh session: old demos/models/results would be mixed in.
    for d in ["demos", "models", "plots"] {
        let _ = std::fs::remove_dir_all(out.join(d));
    }
    let results = out.join("trials.json");
    let _ = std::fs::remove_file(&results);
    let status_file = logs.join("demonstrator.status");
    let _ = std::fs::remove_file(&status_file);
    let _ = std::fs::remove_file(out.join("session.recorded.lcmlog"));
    let port = a.port.unwrap_or(20_000 + (std::process::id() % 20_000) as u16);
    let url = format!("udpm://239.255.76.67:{port}?ttl=0&recv_buf_size=4194304");
    eprintln!(
        "cdsp lab: tasks {:?}, {} demos and {} trials each, seed {}, {} on {url}",
        a.tasks,
        a.demos,
        a.trials,
        a.seed,
        if a.realtime { "live (wall clock)" } else { "lockstep simulated time" }
    );

    // 1. The logger first, and wait until it records. lcm-logger 1.3.1 keeps LCM's default
    // 30-message subscription queue and would drop messages whenever it is descheduled; the
    // preloaded queue shim raises it (nodes::lcm::logger). Without the shim we refuse to start.
    let log_path = out.join("session.lcmlog");
    let _ = std::fs::remove_file(&log_path);
    let shim = nodes::lcm::logger::find_queue_shim(&bin_dir)?;
    let logger = nodes::lcm::logger::logger_command(&url, &log_path, &shim)
        .spawn()
        .context("starting lcm-logger (apt-get install liblcm-bin; tools/lab installs it)")?;
    let mut logger = Proc { name: "lcm-logger".into(), child: logger };
    let lcm = Arc::new(Lcm::new(&url)?);
    let t = Instant::now();
    while std::fs::metadata(&log_path).map(|m| m.len() == 0).unwrap_or(true) {
        lcm.publish("LAB_LOGGER_PROBE", b"probe")?;
        std::thread::sleep(Duration::from_millis(50));
        if t.elapsed() > Duration::from_secs(15) {
            bail!("lcm-logger recorded nothing within 15 s on {url}: is multicast routable? (ip route add 224.0.0.0/4 dev lo)");
        }
    }

    // 2. The nodes.
    let s = |x: u64| (a.seed.wrapping_mul(1000) + x).to_string();
    let mut common = vec!["--lcm-url".to_string(), url.clone()];
    if !a.realtime {
        common.push("--lockstep".into());
    }
    let with = |extra: &[String], seed: String| {
        let mut v = common.clone();
        v.extend(["--seed".to_string(), seed]);
        v.extend(extra.iter().cloned());
        v
    };
    let tasks = a.tasks.join(",");
    let mut procs = vec![
        spawn(
            &bin_dir,
            "demo_logger",
            &with(&["--dataset".into(), out.join("demos").display().to_string()], s(1)),
            &logs,
        )?,
        spawn(
            &bin_dir,
            "trainer",
            &with(&["--models".into(), out.join("models").display().to_string()], s(2)),
            &logs,
        )?,
        spawn(&bin_dir, "pose_generator", &with(&[], s(3)), &logs)?,
    ];
    if a.record {
        procs.push(spawn(
            &bin_dir,
            "session_recorder",
            &with(&["--out".into(), out.join("session.recorded.lcmlog").display().to_string()], s(4)),
            &logs,
        )?);
    }
    let mut dem_args = vec![
        "--tasks".into(),
        tasks,
        "--demos".into(),
        a.demos.to_string(),
        "--trials".into(),
        a.trials.to_string(),
        "--results".into(),
        results.display().to_string(),
    ];
    if let Some(p) = a.push_at {
        dem_args.extend(["--push-at".into(), p.to_string()]);
    }
    if let Some(g) = a.goal_change_at {
        dem_args.extend(["--goal-change-at".into(), g.to_string()]);
    }
    // The demonstrator's seed is the session seed itself (it is recorded in the report).
    let mut dem_with = common.clone();
    dem_with.extend(["--seed".to_string(), a.seed.to_string()]);
    if !a.realtime {
        dem_with.extend(["--status-file".to_string(), status_file.display().to_string()]);
    }
    dem_with.extend(dem_args);
    procs.push(spawn(&bin_dir, "demonstrator", &dem_with, &logs)?);
    let mut followers: Vec<&str> = FOLLOWERS.to_vec();
    if a.record {
        followers.push("session_recorder");
    }
    let mut drv_args = vec!["--followers".to_string(), followers.join(",")];
    if a.realtime {
        drv_args.clear();
    }
    let mut driver = spawn(&bin_dir, "baxter_driver", &with(&drv_args, s(0)), &logs)?;

    // 3. Watch the demonstrator's heartbeat while the session runs. In lockstep it is read from
    // the status file the demonstrator keeps: joining the session URL would make this process one
    // more socket that every datagram of the session wakes.
    let status = Arc::new(Mutex::new(String::from("starting")));
    if a.realtime {
        let st = status.clone();
        lcm.subscribe("HEARTBEAT_DEMONSTRATOR", move |m| {
            if let Ok(h) = cdsp::Heartbeat::decode(&m.data) {
                *st.lock().unwrap() = nodes::runtime::heartbeat_line(&h);
            }
        })?;
    }
    let bar = indicatif::ProgressBar::new_spinner();
    bar.enable_steady_tick(Duration::from_millis(200));
    let driver_status = loop {
        if a.realtime {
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
            if let Some(s) = p.child.try_wait()? {
                if !s.success() {
                    bar.finish_and_clear();
                    bail!(
                        "node {} exited with {s}; see {}",
                        p.name,
                        logs.join(format!("{}.log", p.name)).display()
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
    while procs.iter_mut().any(|p| matches!(p.child.try_wait(), Ok(None)))
        && Instant::now() < end
        && !a.realtime
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(procs);
    std::thread::sleep(Duration::from_millis(300));
    // SAFETY: kill(2) on our own child: SIGINT makes lcm-logger flush and close the log.
    unsafe { libc::kill(logger.child.id() as i32, libc::SIGINT) };
    let _ = logger.child.wait();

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
    let report = serde_json::json!({
        "seed": a.seed,
        "mode": if a.realtime { "realtime" } else { "lockstep" },
        "tasks": reports.iter().map(summarize).collect::<Vec<_>>(),
        "wall_seconds": wall,
    });
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(&report)?)?;
    let md = report_md(&report, &a);
    std::fs::write(out.join("report.md"), &md)?;
    if let Err(e) = super::lab_plots::plot_all(&out, &a.tasks) {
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

fn report_md(r: &serde_json::Value, a: &LabArgs) -> String {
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
        if a.realtime { " --realtime" } else { "" },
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
