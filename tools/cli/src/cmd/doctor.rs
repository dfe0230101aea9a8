//! `cdsp doctor [--lcm-url URL] [--json]`: an LCM preflight for this host. It finds what a node on
//! this URL will meet — the multicast route and interface, the TTL against where the peers are,
//! the kernel's receive buffer limit against the URL's `recv_buf_size`, whether a datagram sent to
//! the group comes back, who else is on the group and port, and the clock offset to the hosts
//! whose heartbeats it hears — and prints each check with what it found and the command that
//! fixes it. Exit status: 0 when no check fails (`--strict`: and none warns), 1 when one does,
//! 2 when the URL is not one LCM would accept.
//!
//! It opens its sockets the way LCM does ([`super::udpm`]) and publishes its self-test message on
//! `CDSP_DOCTOR` (a logger on the bus records it, as it records LCM's `LCM_SELF_TEST`); while it
//! listens it says there, five times a second, which hosts it hears, so that doctors run at the
//! same time on two hosts each report whether traffic flows both ways (`reach`). The verdicts
//! are pure functions of what it found ([`super::doctor_checks`]).
//!
//! ```text
//! $ ip netns exec h8 cdsp doctor --lcm-url 'udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304'
//! ```

use super::doctor_checks::{
    self as dc, Check, Facts, Heard, HeartbeatSeen, Iface, SelfTest, Status, DOCTOR_CHANNEL,
};
use super::udpm::{self, Receiver, Sender, UdpmUrl};
use lcmtypes::{cdsp, LcmMessage};
use serde_json::json;
use std::collections::{BTreeMap, BTreeSet};
use std::net::Ipv4Addr;
use std::time::{Duration, Instant};

/// `cdsp doctor` flags.
#[derive(clap::Args, Debug)]
pub struct DoctorArgs {
    /// The LCM URL to check (default: $LCM_DEFAULT_URL, else LCM's default).
    #[arg(long, env = "LCM_DEFAULT_URL", default_value = "udpm://239.255.76.67:7667?ttl=0")]
    pub lcm_url: String,
    /// Print one JSON object (checks, senders, clock estimates) instead of text.
    #[arg(long)]
    pub json: bool,
    /// Seconds to listen for other traffic and heartbeats (heartbeats come about once a second).
    #[arg(long, default_value_t = 1.0)]
    pub listen: f64,
    /// Seconds to wait for the self-test datagram to come back.
    #[arg(long, default_value_t = 1.0)]
    pub timeout: f64,
    /// A host clock further than this from this host's warns (ms).
    #[arg(long, default_value_t = 20.0)]
    pub max_offset_ms: f64,
    /// Warnings fail too (exit 1).
    #[arg(long)]
    pub strict: bool,
}

/// Runs the checks and prints them; `Ok(true)` when they pass.
pub fn run(a: DoctorArgs) -> anyhow::Result<bool> {
    let url = UdpmUrl::parse(&a.lcm_url)?;
    for (name, v) in [("--listen", a.listen), ("--timeout", a.timeout), ("--max-offset-ms", a.max_offset_ms)]
    {
        anyhow::ensure!(
            v.is_finite() && v >= 0.0,
            "{name} must be a non-negative number of seconds, got {v}"
        );
    }
    let facts = probe(url, &a);
    let checks = dc::evaluate(&facts);
    let pass = checks.iter().all(|c| c.status < Status::Warn || (!a.strict && c.status == Status::Warn));
    if a.json {
        println!("{}", to_json(&facts, &checks, pass));
    } else {
        print_text(&facts, &checks, pass);
    }
    Ok(pass)
}

fn read_u64(path: &str) -> Option<u64> {
    std::fs::read_to_string(path).ok()?.trim().parse().ok()
}

/// Interfaces with their flags (`/sys/class/net`) and IPv4 addresses (`getifaddrs`).
fn interfaces() -> BTreeMap<String, Iface> {
    let mut m = BTreeMap::new();
    if let Ok(dir) = std::fs::read_dir("/sys/class/net") {
        for e in dir.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            let flags = std::fs::read_to_string(e.path().join("flags"))
                .ok()
                .and_then(|s| u32::from_str_radix(s.trim().trim_start_matches("0x"), 16).ok())
                .unwrap_or(0);
            m.insert(name, Iface { flags, addrs: Vec::new() });
        }
    }
    let mut ifa: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills a list we walk read-only and free once.
    unsafe {
        if libc::getifaddrs(&mut ifa) == 0 {
            let mut p = ifa;
            while !p.is_null() {
                let a = (*p).ifa_addr;
                if !a.is_null() && (*a).sa_family as i32 == libc::AF_INET {
                    let sin = &*(a as *const libc::sockaddr_in);
                    let name = std::ffi::CStr::from_ptr((*p).ifa_name).to_string_lossy().into_owned();
                    let ip = Ipv4Addr::from(u32::from_be(sin.sin_addr.s_addr));
                    m.entry(name).or_default().addrs.push(ip);
                }
                p = (*p).ifa_next;
            }
            libc::freeifaddrs(ifa);
        }
    }
    m
}

/// Sockets, self-test and listening: everything the checks judge.
fn probe(url: UdpmUrl, a: &DoctorArgs) -> Facts {
    let kernel_route = udpm::route_source(url.addr()).map_err(|e| e.to_string());
    let routes = dc::parse_proc_route(&std::fs::read_to_string("/proc/net/route").unwrap_or_default());
    let mut facts = Facts {
        url: url.clone(),
        interfaces: interfaces(),
        routes,
        kernel_route,
        rmem_max: read_u64("/proc/sys/net/core/rmem_max"),
        rmem_default: read_u64("/proc/sys/net/core/rmem_default"),
        rcvbuf_reported: None,
        self_test: SelfTest::Error { what: "not run".into(), errno: 0 },
        heard: None,
        max_offset_us: (a.max_offset_ms * 1e3) as i64,
    };
    let fail = |e: udpm::SockError| SelfTest::Error { what: e.to_string(), errno: e.errno };
    let rx = match Receiver::open(&url) {
        Ok(r) => r,
        Err(e) => {
            facts.self_test = fail(e);
            return facts;
        }
    };
    facts.rcvbuf_reported = Some(rx.rcvbuf_reported);
    let tx = match Sender::open(&url) {
        Ok(t) => t,
        Err(e) => {
            facts.self_test = fail(e);
            return facts;
        }
    };
    let mut listener = Listener::new(&facts);
    facts.self_test = self_test(&rx, &tx, &mut listener, Duration::from_secs_f64(a.timeout));
    let mut seq = match &facts.self_test {
        SelfTest::Heard { sent, .. } | SelfTest::Silent { sent, .. } => *sent,
        SelfTest::Error { .. } => 0,
    };
    let t0 = Instant::now();
    let until = t0 + Duration::from_secs_f64(a.listen);
    let mut next_hello = t0;
    loop {
        let now = Instant::now();
        if now >= until {
            break;
        }
        if now >= next_hello {
            // A doctor on another host learns from this whether it is heard here. A failed send
            // is the self-test's to report.
            let _ = tx.send(&udpm::encode_short(
                seq,
                DOCTOR_CHANNEL,
                &dc::hello_payload(&listener.remote_heard()),
            ));
            seq = seq.wrapping_add(1);
            next_hello = now + HELLO_PERIOD;
        }
        match rx.recv(until.min(next_hello).saturating_duration_since(Instant::now())) {
            Ok(Some(d)) => listener.take(&d, tx.port()),
            Ok(None) => {}
            Err(e) => {
                facts.self_test = fail(e);
                break;
            }
        }
    }
    listener.heard.seconds = t0.elapsed().as_secs_f64();
    facts.heard = Some(listener.heard);
    facts
}

/// Sends LC02 datagrams on [`DOCTOR_CHANNEL`] every 100 ms (as LCM's own self-test retransmits)
/// until one comes back or `timeout` passes; other traffic meanwhile goes to the listener.
fn self_test(rx: &Receiver, tx: &Sender, listener: &mut Listener, timeout: Duration) -> SelfTest {
    let nonce = format!("cdsp doctor pid {} t {}", std::process::id(), nodes::runtime::live::wall_utime());
    let channel = DOCTOR_CHANNEL.to_string();
    let start = Instant::now();
    let mut sent_at = Vec::new();
    while start.elapsed() <= timeout {
        let seq = sent_at.len() as u32;
        if let Err(e) = tx.send(&udpm::encode_short(seq, &channel, nonce.as_bytes())) {
            return SelfTest::Error { what: e.to_string(), errno: e.errno };
        }
        sent_at.push(Instant::now());
        let next = Instant::now() + Duration::from_millis(100);
        loop {
            let left = next.min(start + timeout).saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            match rx.recv(left) {
                Ok(Some(d)) => {
                    let mine = udpm::parse_datagram(&d.bytes).filter(|h| {
                        h.channel.as_deref() == Some(DOCTOR_CHANNEL)
                            && d.bytes[h.payload_at..] == *nonce.as_bytes()
                            && Some(d.from.port()) == tx.port()
                    });
                    if let Some(h) = mine {
                        let rtt = sent_at[h.sequence as usize].elapsed();
                        return SelfTest::Heard {
                            channel,
                            sent: sent_at.len() as u32,
                            rtt_us: rtt.as_micros() as i64,
                        };
                    }
                    listener.take(&d, tx.port());
                }
                Ok(None) => {}
                Err(e) => return SelfTest::Error { what: e.to_string(), errno: e.errno },
            }
        }
    }
    SelfTest::Silent { channel, sent: sent_at.len() as u32, waited_ms: timeout.as_millis() as u64 }
}

/// How often a listening doctor says which hosts it hears.
const HELLO_PERIOD: Duration = Duration::from_millis(200);

/// Tallies what other senders publish.
struct Listener {
    local: BTreeSet<Ipv4Addr>,
    heard: Heard,
}

impl Listener {
    fn new(f: &Facts) -> Self {
        Self { local: f.local_addrs(), heard: Heard::default() }
    }

    /// The other hosts heard so far.
    fn remote_heard(&self) -> BTreeSet<Ipv4Addr> {
        self.heard.senders.keys().map(|a| *a.ip()).filter(|a| !self.local.contains(a)).collect()
    }

    fn take(&mut self, d: &udpm::Received, own_port: Option<u16>) {
        if Some(d.from.port()) == own_port && self.local.contains(d.from.ip()) {
            return;
        }
        let Some(h) = udpm::parse_datagram(&d.bytes) else {
            self.heard.foreign += 1;
            return;
        };
        self.heard.senders.entry(d.from).or_default().add(&h);
        let Some(ch) = h.channel.as_deref() else { return };
        if h.fragment.is_none() && ch == DOCTOR_CHANNEL {
            let peer = self.heard.doctors.entry(d.from).or_default();
            if let Some(heard) = dc::parse_hello(&d.bytes[h.payload_at..]) {
                peer.hellos += 1;
                peer.hears_us |= heard.iter().any(|a| self.local.contains(a));
            }
        }
        if h.fragment.is_none() && ch == nodes::runtime::lockstep::SIM_CLOCK_CHANNEL {
            self.heard.sim_clock = true;
        }
        if h.fragment.is_none() && ch.starts_with("HEARTBEAT_") {
            if let Ok(hb) = cdsp::Heartbeat::decode(&d.bytes[h.payload_at..]) {
                self.heard.heartbeats.push(HeartbeatSeen {
                    from: d.from,
                    channel: ch.to_string(),
                    node: hb.node,
                    utime: hb.utime,
                    recv_utime: d.recv_utime,
                });
            }
        }
    }
}

fn to_json(f: &Facts, checks: &[Check], pass: bool) -> serde_json::Value {
    let checks: Vec<_> = checks
        .iter()
        .map(|c| json!({"check": c.id, "status": c.status.as_str(), "found": c.found, "fix": c.fix}))
        .collect();
    let local = f.local_addrs();
    let senders: Vec<_> = f
        .heard
        .iter()
        .flat_map(|h| &h.senders)
        .map(|(a, t)| {
            json!({
                "addr": a.to_string(),
                "local": local.contains(a.ip()),
                "datagrams": t.datagrams,
                "messages": t.messages,
                "missing": t.missing,
                "channels": t.channels,
            })
        })
        .collect();
    let clock: Vec<_> = dc::clock_estimates(f)
        .iter()
        .map(|e| {
            json!({
                "host": e.host.to_string(),
                "local": e.local,
                "nodes": e.nodes,
                "samples": e.samples,
                "offset_ms": e.offset_us as f64 / 1e3,
            })
        })
        .collect();
    json!({
        "url": f.url.to_string(),
        "pass": pass,
        "checks": checks,
        "senders": senders,
        "clock": clock,
        "doctors": f.heard.iter().flat_map(|h| &h.doctors).map(|(a, p)| json!({
            "addr": a.to_string(), "hellos": p.hellos, "hears_us": p.hears_us,
        })).collect::<Vec<_>>(),
        "rmem_max": f.rmem_max,
        "rmem_default": f.rmem_default,
        "listened_s": f.heard.as_ref().map(|h| h.seconds),
    })
}

fn print_text(f: &Facts, checks: &[Check], pass: bool) {
    println!("cdsp doctor: {}", f.url);
    for c in checks {
        let tag = match c.status {
            Status::Ok => "ok  ",
            Status::Skip => "skip",
            Status::Warn => "WARN",
            Status::Fail => "FAIL",
        };
        println!("  {tag}  {:<12} {}", c.id, c.found);
        if let Some(fix) = &c.fix {
            println!("        {:<12} fix: {fix}", "");
        }
    }
    let n = |s| checks.iter().filter(|c| c.status == s).count();
    let verdict = if pass { "pass" } else { "FAIL" };
    println!(
        "{verdict}: {} failed, {} warning(s), {} ok, {} skipped",
        n(Status::Fail),
        n(Status::Warn),
        n(Status::Ok),
        n(Status::Skip)
    );
}
