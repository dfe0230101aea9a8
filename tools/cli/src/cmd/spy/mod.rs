//! `cdsp spy`: a terminal monitor of an LCM udpm session.
//!
//! It reads the session's datagrams with a socket of its own (see [`socket`]), so besides what
//! lcm-spy shows per channel (type by fingerprint, count, rate, inter-arrival median / 99th
//! percentile / jitter over a window, bandwidth, undecodable messages) it counts, per
//! publishing socket, the messages **lost** (gaps in the udpm sequence numbers) and reordered,
//! and the datagrams that were not LCM at all. It compares each channel's rate with the rate
//! expected of it and flags a stream that runs slow or stops, lists every node's last
//! heartbeat with its age (stale after three missed periods), and shows a channel's last
//! message field by field with a plot of any numeric field over the last seconds.
//!
//! ```text
//! $ cdsp spy --lcm-url 'udpm://239.255.76.67:7851?ttl=0'         # the terminal UI
//! $ cdsp spy --lcm-url 'udpm://239.255.76.67:7851?ttl=0' --duration 5 --json
//! {"channels":{"JOINT_STATE":{"type":"cdsp.joint_state_t","count":500,"hz":100.0,…}},
//!  "nodes":{"trainer":{"state":"RUNNING","status":"idle","age_s":0.4,"stale":false}},
//!  "senders":{"127.0.0.1:51234":{"received":1510,"lost":0,"reordered":0}}}
//! ```
//!
//! Headless (`--duration S --json`) it listens S seconds (or until SIGINT / SIGTERM) and prints
//! one JSON object (its keys are [`spy_core::monitor::Monitor::report`]'s), then one line on
//! stderr with what the spy itself saw: datagrams, bad datagrams, drops in its own socket, its
//! CPU use.
//!
//! Two things are meant to be swapped: [`decoder`] (the compiled types today; a run-time type
//! database goes in front of them) and [`expected_rates`] (today's lab periods; a channel
//! registry can fill the table instead).

pub mod app;
pub mod socket;
pub mod view;

use anyhow::{bail, Context as _};
use app::{App, Command};
use ratatui::crossterm::event::{self, Event, KeyEventKind};
use socket::{Received, ReceiverState, UdpmUrl};
use spy_core::decode::{CompiledTypes, Decoded, Decoder};
use spy_core::expected::ExpectedRates;
use spy_core::monitor::{Monitor, Options};
use spy_core::Stamp;
use std::io::Write as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct SpyArgs {
    /// The session's LCM URL (udpm only) [default: $LCM_DEFAULT_URL, else LCM's default
    /// udpm://239.255.76.67:7667?ttl=0].
    #[arg(long, env = "LCM_DEFAULT_URL")]
    pub lcm_url: Option<String>,
    /// Listen this many seconds, then stop (with --json: then print the report; SIGINT or
    /// SIGTERM stops a --json listen early, report included).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Print one JSON object instead of showing the terminal UI (needs --duration).
    #[arg(long)]
    pub json: bool,
    /// Window of the rates, percentiles, jitter and bandwidth [s].
    #[arg(long, default_value_t = 5.0)]
    pub window: f64,
    /// How far back a plot reaches [s].
    #[arg(long, default_value_t = 10.0)]
    pub history: f64,
    /// Receive buffer asked of the kernel for the spy's socket [bytes].
    #[arg(long, default_value_t = 32 << 20)]
    pub recv_buffer: usize,
    /// Also decode the types defined by the .lcm files under DIR (recursively; repeatable); they
    /// override compiled types of the same fingerprint (as `cdsp log cat --types`).
    #[arg(long, value_name = "DIR")]
    pub types: Vec<std::path::PathBuf>,
}

/// How payloads are decoded: the types of the `.lcm` files under `types` first (parsed at run
/// time), then the types compiled into this build.
pub fn decoder(types: &[std::path::PathBuf]) -> anyhow::Result<Box<dyn Decoder>> {
    if types.is_empty() {
        return Ok(Box::new(CompiledTypes));
    }
    let db = super::log::type_db(types)?;
    let from_dirs = move |payload: &[u8]| match db.decode(payload) {
        Ok(d) => Decoded::Message { type_name: d.type_name, value: d.value },
        // Unknown here: the compiled types (a fallback that also names the fingerprint).
        Err(lcm_typedb::DecodeError::UnknownFingerprint { found, .. }) => {
            Decoded::UnknownType { fingerprint: found }
        }
        Err(e) => Decoded::Invalid {
            type_name: None,
            fingerprint: lcmtypes::wire::peek_fingerprint(payload).ok(),
            error: e.to_string(),
        },
    };
    Ok(Box::new(spy_core::decode::Layered { first: from_dirs, then: CompiledTypes }))
}

/// What rate each channel is expected to keep: the registry's channels that are periodic all
/// session long (streams that run only while something happens, such as `POSE_COMMAND`, would
/// warn whenever they rest).
pub fn expected_rates() -> ExpectedRates {
    use nodes::lab::registry::{Rate, CHANNELS};
    let mut t = ExpectedRates::new();
    for c in CHANNELS {
        if let Rate::Periodic { period_us } = c.rate {
            t.insert(c.name, std::time::Duration::from_micros(period_us.max(0) as u64));
        }
    }
    t
}

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    INTERRUPTED.store(true, Ordering::SeqCst);
}

/// SIGINT and SIGTERM end a headless listen early, with the report printed.
fn stop_on_signals() {
    // SAFETY: the handler only stores to an atomic.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
}

/// CPU time (user + system) of this process so far.
fn cpu_time() -> Duration {
    // SAFETY: getrusage fills the struct we pass.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let tv = |t: libc::timeval| Duration::new(t.tv_sec as u64, t.tv_usec as u32 * 1000);
    tv(u.ru_utime) + tv(u.ru_stime)
}

struct Session {
    url: String,
    monitor: Monitor,
    rx: crossbeam_channel::Receiver<Received>,
    state: Arc<ReceiverState>,
    thread: Option<std::thread::JoinHandle<()>>,
    origin: Instant,
    recv_buffer: usize,
}

impl Session {
    fn start(a: &SpyArgs) -> anyhow::Result<Session> {
        if !(a.window > 0.0 && a.history > 0.0) {
            bail!("--window and --history must be positive (got {} and {})", a.window, a.history);
        }
        let url =
            a.lcm_url.clone().filter(|u| !u.is_empty()).unwrap_or_else(|| socket::LCM_DEFAULT_URL.into());
        let parsed = UdpmUrl::parse(&url)?;
        let sock = socket::open(&parsed, a.recv_buffer)?;
        let recv_buffer = sock.recv_buffer;
        let origin = Instant::now();
        let (tx, rx) = crossbeam_channel::unbounded();
        let state = Arc::new(ReceiverState::default());
        let thread =
            socket::spawn_receiver(sock, origin, tx, state.clone()).context("starting the receive thread")?;
        let opts = Options {
            window_us: (a.window * 1e6) as i64,
            history_us: (a.history * 1e6) as i64,
            ..Options::default()
        };
        let monitor = Monitor::new(decoder(&a.types)?, expected_rates(), opts);
        eprintln!(
            "cdsp spy: listening on {url} (group {}, port {}), receive buffer {} bytes",
            parsed.group, parsed.port, recv_buffer
        );
        Ok(Session { url, monitor, rx, state, thread: Some(thread), origin, recv_buffer })
    }

    fn now(&self) -> Stamp {
        Stamp(self.origin.elapsed().as_micros() as i64)
    }

    /// Feeds what has arrived into the monitor, for at most `budget`.
    fn drain(&mut self, budget: Duration) {
        let end = Instant::now() + budget;
        let mut n = 0u32;
        while let Ok(r) = self.rx.try_recv() {
            self.monitor.ingest(r.at, r.from, &r.data);
            n += 1;
            if n % 256 == 0 && Instant::now() > end {
                break;
            }
        }
    }

    fn stop(&mut self) {
        self.state.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.stop();
    }
}

pub fn run(a: SpyArgs) -> anyhow::Result<()> {
    if a.json && a.duration.is_none() {
        bail!("--json prints one report at the end: give --duration S as well");
    }
    if let Some(d) = a.duration {
        if !(d > 0.0 && d.is_finite()) {
            bail!("--duration must be a positive number of seconds (got {d})");
        }
    }
    let mut s = Session::start(&a)?;
    if a.json {
        headless(&mut s, a.duration.expect("checked"))
    } else {
        tui(&mut s, a.duration, a.history)
    }
}

fn headless(s: &mut Session, duration: f64) -> anyhow::Result<()> {
    stop_on_signals();
    let (cpu0, wall0) = (cpu_time(), Instant::now());
    let end = s.origin + Duration::from_secs_f64(duration);
    // In batches: waiting on the channel for each datagram would wake this thread ~9,000
    // times a second in a lockstep lab session (it doubled the spy's CPU use).
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        if INTERRUPTED.load(Ordering::SeqCst) {
            break;
        }
        std::thread::sleep(left.min(Duration::from_millis(20)));
        while let Ok(r) = s.rx.try_recv() {
            s.monitor.ingest(r.at, r.from, &r.data);
        }
    }
    let now = s.now();
    s.stop();
    // What was received before the end but not yet processed still counts.
    while let Ok(r) = s.rx.try_recv() {
        if r.at <= now {
            s.monitor.ingest(r.at, r.from, &r.data);
        }
    }
    let report = s.monitor.report(now);
    let mut out = std::io::stdout().lock();
    serde_json::to_writer(&mut out, &report)?;
    writeln!(out)?;
    let (cpu, wall) = (cpu_time() - cpu0, wall0.elapsed());
    let t = s.monitor.totals();
    eprintln!(
        "cdsp spy: {} datagrams ({} bad), {} messages in {:.1} s; {} dropped by the kernel in the spy's socket; \
         cpu {:.1}% of one core",
        t.datagrams,
        t.bad,
        t.messages,
        wall.as_secs_f64(),
        s.state.kernel_drops.load(Ordering::Relaxed),
        100.0 * cpu.as_secs_f64() / wall.as_secs_f64().max(1e-9)
    );
    Ok(())
}

fn snapshot(s: &mut Session, app: &App, cpu_percent: Option<f64>, history_s: f64) -> view::Snapshot {
    let header = view::Header {
        url: s.url.clone(),
        kernel_drops: s.state.kernel_drops.load(Ordering::Relaxed),
        recv_buffer: s.recv_buffer,
        cpu_percent,
        backlog: s.rx.len(),
        history_s,
    };
    let now = s.now();
    view::Snapshot::take(&mut s.monitor, app, now, header)
}

fn tui(s: &mut Session, duration: Option<f64>, history_s: f64) -> anyhow::Result<()> {
    // ratatui::init switches to the alternate screen and raw mode, and restores the terminal on
    // a panic as well.
    let mut terminal = ratatui::init();
    let result = (|| -> anyhow::Result<()> {
        let mut app = App::default();
        let end = duration.map(|d| s.origin + Duration::from_secs_f64(d));
        let frame = Duration::from_millis(250);
        let (mut cpu0, mut wall0) = (cpu_time(), Instant::now());
        let mut cpu_percent = None;
        let mut next_draw = Instant::now();
        loop {
            s.drain(Duration::from_millis(40));
            let now = Instant::now();
            if end.is_some_and(|e| now >= e) {
                return Ok(());
            }
            if now >= next_draw {
                let wall = wall0.elapsed();
                if wall >= Duration::from_secs(1) {
                    let cpu = cpu_time();
                    cpu_percent = Some(100.0 * (cpu - cpu0).as_secs_f64() / wall.as_secs_f64());
                    (cpu0, wall0) = (cpu, Instant::now());
                }
                let snap = snapshot(s, &app, cpu_percent, history_s);
                terminal.draw(|f| view::draw(f, &app, &snap))?;
                next_draw = now + frame;
            }
            if event::poll(Duration::from_millis(20))? {
                let Event::Key(key) = event::read()? else { continue };
                if key.kind != KeyEventKind::Press {
                    continue;
                }
                let snap = snapshot(s, &app, cpu_percent, history_s);
                let names: Vec<String> = snap.rows.iter().map(|r| r.name.clone()).collect();
                match app.on_key(key, &names, &snap.fields) {
                    Some(Command::Quit) => return Ok(()),
                    Some(Command::Watch { channel, path }) => s.monitor.watch(&channel, path),
                    Some(Command::Unwatch) => s.monitor.unwatch(),
                    None => {}
                }
                next_draw = Instant::now();
            }
        }
    })();
    ratatui::restore();
    result
}

#[cfg(test)]
mod types_tests {
    use super::*;
    use lcmtypes::LcmMessage;

    /// A `--types` directory overrides a compiled type by fingerprint: the same members under
    /// another package and name (names are not hashed) decode as the directory's type; the rest
    /// still decode with the compiled types.
    #[test]
    fn types_dir_types_come_first_then_the_compiled_ones() {
        let dir = tempfile::tempdir().unwrap();
        let src = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../lcmtypes/lcm/heartbeat_t.lcm"),
        )
        .unwrap()
        .replace("package cdsp;", "package other;")
        .replace("struct heartbeat_t", "struct beat_t");
        std::fs::write(dir.path().join("beat_t.lcm"), src).unwrap();
        let d = decoder(&[dir.path().to_path_buf()]).unwrap();
        let hb = lcmtypes::cdsp::Heartbeat { node: "trainer".into(), ..Default::default() };
        match d.decode(&hb.encode().unwrap()) {
            Decoded::Message { type_name, value } => {
                assert_eq!(type_name, "other.beat_t");
                assert_eq!(value["node"], "trainer");
            }
            other => panic!("{other:?}"),
        }
        let clock = lcmtypes::cdsp::SimClock::new(5, 1);
        match d.decode(&clock.encode().unwrap()) {
            Decoded::Message { type_name, .. } => assert_eq!(type_name, "cdsp.sim_clock_t"),
            other => panic!("{other:?}"),
        }
        assert!(matches!(d.decode(&[0x01; 12]), Decoded::UnknownType { .. }));
        let bad = tempfile::tempdir().unwrap();
        std::fs::write(bad.path().join("x.lcm"), "package p; struct s { int32_t }").unwrap();
        assert!(decoder(&[bad.path().to_path_buf()]).is_err(), "a syntax error is refused");
    }

    #[test]
    fn expected_rates_come_from_the_registry() {
        let r = expected_rates();
        assert_eq!(r.get("JOINT_STATE").map(|e| e.period), Some(std::time::Duration::from_millis(10)));
        assert_eq!(r.get("HEARTBEAT_TRAINER").map(|e| e.period), Some(std::time::Duration::from_secs(1)));
        assert_eq!(r.get("POSE_COMMAND").map(|e| e.period), None, "runs only while a plan runs");
    }
}
