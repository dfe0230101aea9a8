//! The verdicts of `cdsp doctor`, as pure functions of what it found ([`Facts`]): each check says
//! ok / warn / fail / skip, what was found, and the exact command that fixes it. The probing
//! (routes, sysctls, sockets, listening) is in [`super::doctor`]; here nothing touches the system,
//! so every verdict and every fix command is unit-tested.
//!
//! ```text
//! facts (route table, sysctls, socket results, what was heard) -> evaluate(&facts) -> [Check]
//! Check { id: "route", status: Fail, found: "no route for 239.255.76.67: ...",
//!         fix: Some("ip route add 224.0.0.0/4 dev lo") }
//! ```

use super::udpm::{SenderTally, UdpmUrl};
use std::collections::{BTreeMap, BTreeSet};
use std::net::{Ipv4Addr, SocketAddrV4};

/// A check's verdict. `Skip` (nothing to check yet, e.g. no peers on the bus) passes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Status {
    Ok,
    Skip,
    Warn,
    Fail,
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Ok => "ok",
            Status::Skip => "skip",
            Status::Warn => "warn",
            Status::Fail => "fail",
        }
    }
}

/// One check's result.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Check {
    /// Stable name for scripts: `url`, `route`, `ttl`, `reach`, `recv_buffer`, `self_test`,
    /// `traffic`, `clock`.
    pub id: &'static str,
    pub status: Status,
    /// What was found.
    pub found: String,
    /// The command that fixes it (shell syntax), when there is one.
    pub fix: Option<String>,
}

fn check(id: &'static str, status: Status, found: String, fix: Option<String>) -> Check {
    Check { id, status, found, fix }
}

/// One row of `/proc/net/route` (the main routing table).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    pub iface: String,
    pub dest: Ipv4Addr,
    pub mask: Ipv4Addr,
    pub gateway: Ipv4Addr,
    pub metric: u32,
}

impl Route {
    /// `224.0.0.0/4`.
    pub fn prefix(&self) -> String {
        format!("{}/{}", self.dest, u32::from(self.mask).count_ones())
    }
}

/// Parses `/proc/net/route`: addresses are hex of the address bytes in host order.
pub fn parse_proc_route(text: &str) -> Vec<Route> {
    let addr = |h: &str| u32::from_str_radix(h, 16).ok().map(|x| Ipv4Addr::from(x.to_ne_bytes()));
    let mut v = Vec::new();
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() < 8 {
            continue;
        }
        let up = u32::from_str_radix(f[3], 16).is_ok_and(|fl| fl & 1 != 0);
        if let (true, Some(dest), Some(gateway), Some(mask), Ok(metric)) =
            (up, addr(f[1]), addr(f[2]), addr(f[7]), f[6].parse())
        {
            v.push(Route { iface: f[0].to_string(), dest, mask, gateway, metric });
        }
    }
    v
}

/// The route the main table uses for `to`: longest prefix, then lowest metric.
pub fn route_for(routes: &[Route], to: Ipv4Addr) -> Option<&Route> {
    let hit = |r: &&Route| u32::from(to) & u32::from(r.mask) == u32::from(r.dest);
    routes.iter().filter(hit).max_by_key(|r| (u32::from(r.mask).count_ones(), std::cmp::Reverse(r.metric)))
}

/// `IFF_UP`, `IFF_LOOPBACK`, `IFF_MULTICAST` from `<net/if.h>`.
pub const IFF_UP: u32 = 0x1;
pub const IFF_LOOPBACK: u32 = 0x8;
pub const IFF_MULTICAST: u32 = 0x1000;

/// A network interface of this host (namespace).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Iface {
    pub flags: u32,
    pub addrs: Vec<Ipv4Addr>,
}

impl Iface {
    pub fn up(&self) -> bool {
        self.flags & IFF_UP != 0
    }
    pub fn loopback(&self) -> bool {
        self.flags & IFF_LOOPBACK != 0
    }
}

/// What the socket self-test did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SelfTest {
    /// Heard our own datagram back after `rtt_us`.
    Heard { channel: String, sent: u32, rtt_us: i64 },
    /// Sent `sent` datagrams, heard none within `waited_ms`.
    Silent { channel: String, sent: u32, waited_ms: u64 },
    /// A socket call failed (`errno` tells causes apart).
    Error { what: String, errno: i32 },
}

/// A heartbeat heard on the bus.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HeartbeatSeen {
    pub from: SocketAddrV4,
    pub channel: String,
    pub node: String,
    /// The node's clock at publication (µs).
    pub utime: i64,
    /// This host's clock at reception (µs; the kernel's timestamp).
    pub recv_utime: i64,
}

/// What listening on the group heard (our own datagrams left out).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Heard {
    pub seconds: f64,
    pub senders: BTreeMap<SocketAddrV4, SenderTally>,
    pub heartbeats: Vec<HeartbeatSeen>,
    /// Datagrams that are not LCM's.
    pub foreign: u64,
    /// Whether a `SIM_CLOCK` was heard (the session runs on simulated time).
    pub sim_clock: bool,
    /// Other `cdsp doctor`s heard, by sender.
    pub doctors: BTreeMap<SocketAddrV4, PeerDoctor>,
}

/// Another doctor heard on the group: how many hellos, and whether one said it hears this host.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PeerDoctor {
    pub hellos: u32,
    pub hears_us: bool,
}

/// The channel of the doctor's own datagrams (self-test and hellos).
pub const DOCTOR_CHANNEL: &str = "CDSP_DOCTOR";

const HELLO: &str = "cdsp doctor hello heard=";

/// What a doctor publishes while it listens: the hosts it has heard, so that a doctor on each of
/// two hosts tells both directions apart.
pub fn hello_payload(heard: &BTreeSet<Ipv4Addr>) -> Vec<u8> {
    let list: Vec<String> = heard.iter().map(|a| a.to_string()).collect();
    format!("{HELLO}{}", list.join(",")).into_bytes()
}

/// The hosts a hello says its doctor heard; `None` for other payloads (a self-test).
pub fn parse_hello(payload: &[u8]) -> Option<BTreeSet<Ipv4Addr>> {
    let rest = std::str::from_utf8(payload).ok()?.strip_prefix(HELLO)?;
    Some(rest.split(',').filter_map(|a| a.parse().ok()).collect())
}

/// Everything the doctor found; [`evaluate`] turns it into verdicts.
#[derive(Debug, Clone)]
pub struct Facts {
    pub url: UdpmUrl,
    pub interfaces: BTreeMap<String, Iface>,
    pub routes: Vec<Route>,
    /// The kernel's answer for the group (LCM's own `connect(2)` test): the source address, or why not.
    pub kernel_route: Result<Ipv4Addr, String>,
    pub rmem_max: Option<u64>,
    pub rmem_default: Option<u64>,
    /// `SO_RCVBUF` as reported after opening the receive socket like LCM (twice the usable bytes).
    pub rcvbuf_reported: Option<i32>,
    pub self_test: SelfTest,
    /// `None` when the socket could not be opened.
    pub heard: Option<Heard>,
    /// Clock offsets above this warn (µs).
    pub max_offset_us: i64,
}

impl Facts {
    /// This host's addresses, and 0.0.0.0: multicast sent out on lo without a source address
    /// carries that, and only this host can send it.
    pub fn local_addrs(&self) -> BTreeSet<Ipv4Addr> {
        let mut s: BTreeSet<Ipv4Addr> =
            self.interfaces.values().flat_map(|i| i.addrs.iter().copied()).collect();
        s.insert(Ipv4Addr::UNSPECIFIED);
        s
    }

    fn lo_up(&self) -> bool {
        self.interfaces.get("lo").is_none_or(|i| i.up())
    }

    /// The LAN interface a fix should name: the default route's, else the first up multicast one.
    fn lan_iface(&self) -> Option<String> {
        let default = self.routes.iter().find(|r| r.mask.is_unspecified()).map(|r| r.iface.clone());
        default.or_else(|| {
            self.interfaces
                .iter()
                .find(|(_, i)| i.up() && !i.loopback() && i.flags & IFF_MULTICAST != 0 && !i.addrs.is_empty())
                .map(|(n, _)| n.clone())
        })
    }

    /// The command that gives the group a route: lo for ttl=0 (one host), the LAN otherwise.
    fn route_fix(&self) -> String {
        if self.url.ttl == 0 {
            let add = "ip route add 224.0.0.0/4 dev lo";
            return if self.lo_up() { add.into() } else { format!("ip link set lo up && {add}") };
        }
        match self.lan_iface() {
            Some(i) => format!("ip route add 224.0.0.0/4 dev {i}"),
            None => "ip route add 224.0.0.0/4 dev IFACE   # IFACE: the interface on the lab's LAN".into(),
        }
    }

    fn the_route(&self) -> Option<&Route> {
        self.kernel_route.as_ref().ok().and(route_for(&self.routes, self.url.group))
    }
}

/// Every check, in the order they are shown.
pub fn evaluate(f: &Facts) -> Vec<Check> {
    vec![url(f), route(f), ttl(f), reach(f), recv_buffer(f), self_test(f), traffic(f), clock(f)]
}

/// Hellos a doctor sends in a second; fewer than this from a peer are too little overlap to
/// conclude that it does not hear us.
const HELLOS_TO_CONCLUDE: u32 = 3;

fn reach(f: &Facts) -> Check {
    let Some(h) = &f.heard else {
        return check("reach", Status::Skip, "not listened: the socket could not be opened".into(), None);
    };
    let local = f.local_addrs();
    let peers: BTreeMap<Ipv4Addr, PeerDoctor> =
        h.doctors.iter().filter(|(a, _)| !local.contains(a.ip())).fold(BTreeMap::new(), |mut m, (a, p)| {
            let e: &mut PeerDoctor = m.entry(*a.ip()).or_default();
            e.hellos += p.hellos;
            e.hears_us |= p.hears_us;
            m
        });
    if peers.is_empty() {
        return check(
            "reach",
            Status::Skip,
            "no cdsp doctor on another host heard: run it on each host at the same time to test both directions".into(),
            None,
        );
    }
    let list = |want: fn(&PeerDoctor) -> bool| -> Vec<String> {
        peers.iter().filter(|(_, p)| want(p)).map(|(a, _)| a.to_string()).collect()
    };
    let both = list(|p| p.hears_us);
    let one_way = list(|p| !p.hears_us && p.hellos >= HELLOS_TO_CONCLUDE);
    let unsure = list(|p| !p.hears_us && p.hellos < HELLOS_TO_CONCLUDE);
    let mut found = Vec::new();
    if !both.is_empty() {
        found.push(format!("both directions work with {}", both.join(", ")));
    }
    if !one_way.is_empty() {
        found.push(format!(
            "one way only: this host hears {0}, but {0} does not hear this host",
            one_way.join(", ")
        ));
    }
    if !unsure.is_empty() {
        found.push(format!(
            "{} heard too briefly to tell whether it hears this host (a longer --listen on both)",
            unsure.join(", ")
        ));
    }
    let found = found.join("; ");
    if !one_way.is_empty() {
        let fix = if f.url.ttl == 0 {
            format!("--lcm-url '{}'", f.url.with_ttl(1))
        } else {
            format!(
                "ip route get {}   # on {}: multicast must route to the LAN there too; then its firewall (UDP port {}) and the switch's IGMP snooping",
                f.url.group,
                one_way.join(", "),
                f.url.port
            )
        };
        return check("reach", Status::Fail, found, Some(fix));
    }
    let status = if unsure.is_empty() { Status::Ok } else { Status::Warn };
    check("reach", status, found, None)
}

fn url(f: &Facts) -> Check {
    let u = &f.url;
    let what = format!(
        "group {} port {} ttl {} recv_buf_size {}",
        u.group,
        u.port,
        u.ttl,
        u.recv_buf_size.map_or("(kernel default)".into(), |b| b.to_string())
    );
    if u.unknown.is_empty() {
        return check("url", Status::Ok, what, None);
    }
    let clean = UdpmUrl { unknown: Vec::new(), ..u.clone() };
    check(
        "url",
        Status::Warn,
        format!("{what}; LCM ignores the unknown parameter(s) {}", u.unknown.join(", ")),
        Some(format!("--lcm-url '{clean}'")),
    )
}

fn route(f: &Facts) -> Check {
    let g = f.url.group;
    let src = match &f.kernel_route {
        Err(e) => {
            let lo = if f.lo_up() { "" } else { "; lo is down" };
            return check(
                "route",
                Status::Fail,
                format!("no route for {g}: {e} (LCM cannot be created){lo}"),
                Some(f.route_fix()),
            );
        }
        Ok(src) => *src,
    };
    let Some(r) = route_for(&f.routes, g) else {
        return check(
            "route",
            Status::Ok,
            format!("the kernel routes {g} with source {src} (not through the main table: a policy rule)"),
            None,
        );
    };
    let iface = f.interfaces.get(&r.iface).cloned().unwrap_or_default();
    let via = if r.mask.is_unspecified() { "the default route" } else { "route" };
    let src = if src.is_unspecified() { String::new() } else { format!(", source {src}") };
    let found = format!("{g} goes out dev {} ({via} {}{src})", r.iface, r.prefix());
    if !iface.loopback() && iface.flags & IFF_MULTICAST == 0 {
        return check(
            "route",
            Status::Fail,
            format!("{found}, but {} has multicast switched off", r.iface),
            Some(format!("ip link set {} multicast on", r.iface)),
        );
    }
    check("route", Status::Ok, found, None)
}

fn ttl(f: &Facts) -> Check {
    let t = f.url.ttl;
    let local = f.local_addrs();
    let remote: BTreeSet<Ipv4Addr> = f
        .heard
        .iter()
        .flat_map(|h| h.senders.keys())
        .map(|a| *a.ip())
        .filter(|ip| !local.contains(ip))
        .collect();
    let remote_list = remote.iter().map(|a| a.to_string()).collect::<Vec<_>>().join(", ");
    let on_lo = f.the_route().and_then(|r| f.interfaces.get(&r.iface)).is_some_and(|i| i.loopback());
    match t {
        0 if remote.is_empty() => {
            check("ttl", Status::Ok, "ttl=0: this host's messages stay on it (one machine)".into(), None)
        }
        0 => check(
            "ttl",
            Status::Fail,
            format!("ttl=0 keeps this host's messages on it, but peers on other hosts are on the bus ({remote_list}): they never hear this host"),
            Some(format!("--lcm-url '{}'", f.url.with_ttl(1))),
        ),
        _ if on_lo => check(
            "ttl",
            Status::Warn,
            format!("ttl={t}, but multicast is routed via the loopback interface: messages never leave this host"),
            Some(match f.lan_iface() {
                Some(i) => format!("ip route replace 224.0.0.0/4 dev {i}"),
                None => "ip route replace 224.0.0.0/4 dev IFACE   # IFACE: the interface on the lab's LAN".into(),
            }),
        ),
        1 => {
            let peers = if remote.is_empty() { String::new() } else { format!("; peers heard from {remote_list}") };
            check("ttl", Status::Ok, format!("ttl=1: messages reach this LAN segment, not beyond a router{peers}"), None)
        }
        _ => check(
            "ttl",
            Status::Warn,
            format!("ttl={t} lets messages cross {} router(s) (LCM advises 1 on a LAN)", t - 1),
            Some(format!("--lcm-url '{}'", f.url.with_ttl(1))),
        ),
    }
}

fn recv_buffer(f: &Facts) -> Check {
    let max = f.rmem_max.map_or("unknown".into(), |m| m.to_string());
    let Some(want) = f.url.recv_buf_size else {
        let def = f.rmem_default.map_or("unknown".into(), |d| d.to_string());
        // The lab's URL asks for 4 MiB (a model or a batch of demonstrations in flight).
        let lab = 4 * 1024 * 1024u64;
        let mut fix = format!("--lcm-url '{}'", f.url.with_recv_buf(lab));
        if f.rmem_max.is_some_and(|m| m < lab) {
            fix = format!("sysctl -w net.core.rmem_max={lab} && {fix}");
        }
        return check(
            "recv_buffer",
            Status::Warn,
            format!("no recv_buf_size in the URL: each socket gets the kernel default ({def} bytes, net.core.rmem_default); a burst of large messages overflows it and LCM drops them silently"),
            Some(fix),
        );
    };
    let granted = f.rcvbuf_reported.map(|r| r.max(0) as u64 / 2);
    let short = match (granted, f.rmem_max) {
        (Some(g), _) => g < want,
        (None, Some(m)) => m < want,
        (None, None) => false,
    };
    let granted_txt = granted.map_or(String::new(), |g| format!(", a socket opened like LCM's got {g}"));
    if short {
        return check(
            "recv_buffer",
            Status::Fail,
            format!("the URL asks for recv_buf_size={want} bytes, but net.core.rmem_max is {max}{granted_txt}: the kernel grants less, silently, and datagrams are dropped under load"),
            Some(format!("sysctl -w net.core.rmem_max={want}")),
        );
    }
    check(
        "recv_buffer",
        Status::Ok,
        format!("recv_buf_size={want} bytes within net.core.rmem_max={max}{granted_txt}"),
        None,
    )
}

fn self_test(f: &Facts) -> Check {
    let port = f.url.port;
    match &f.self_test {
        SelfTest::Heard { channel, sent, rtt_us } => check(
            "self_test",
            Status::Ok,
            format!(
                "sent {sent} LC02 datagram(s) on {channel} to {}, heard one back after {:.3} ms",
                f.url.addr(),
                *rtt_us as f64 / 1e3
            ),
            None,
        ),
        SelfTest::Silent { channel, sent, waited_ms } => check(
            "self_test",
            Status::Fail,
            format!("sent {sent} datagram(s) on {channel} to {}, heard none back in {waited_ms} ms: a firewall drops them, or multicast loopback is off", f.url.addr()),
            Some(format!("nft insert rule inet filter input udp dport {port} accept   # or: iptables -I INPUT -p udp --dport {port} -j ACCEPT")),
        ),
        SelfTest::Error { what, errno } => {
            let fix = match *errno {
                libc::ENODEV | libc::ENETUNREACH | libc::EADDRNOTAVAIL => Some(f.route_fix()),
                libc::EPERM | libc::EACCES => Some(format!(
                    "nft insert rule inet filter output udp dport {port} accept   # a firewall refuses the send"
                )),
                libc::EADDRINUSE => Some(format!("ss -ulpn 'sport = :{port}'   # find the program that holds the port without SO_REUSEADDR")),
                _ => None,
            };
            check("self_test", Status::Fail, format!("the socket test failed: {what}"), fix)
        }
    }
}

fn addr_list<'a>(addrs: impl Iterator<Item = &'a SocketAddrV4>) -> String {
    addrs.map(|a| a.to_string()).collect::<Vec<_>>().join(" and ")
}

fn traffic(f: &Facts) -> Check {
    let Some(h) = &f.heard else {
        return check("traffic", Status::Skip, "not listened: the socket could not be opened".into(), None);
    };
    let other_port = f.url.port.checked_add(2).unwrap_or(f.url.port - 2);
    let move_fix = Some(format!(
        "--lcm-url '{}'   # another port (a lockstep session also uses port+1 for acknowledgements)",
        f.url.with_port(other_port)
    ));
    let is_doctor = |t: &SenderTally| t.channels.keys().all(|c| c == DOCTOR_CHANNEL);
    let doctors = h.senders.values().filter(|t| !t.channels.is_empty() && is_doctor(t)).count();
    let others: BTreeMap<&SocketAddrV4, &SenderTally> =
        h.senders.iter().filter(|(_, t)| t.channels.is_empty() || !is_doctor(t)).collect();
    let doctors = if doctors > 0 { format!(" (and {doctors} other cdsp doctor(s))") } else { String::new() };
    if others.is_empty() {
        let foreign = if h.foreign > 0 {
            format!(" ({} datagrams that are not LCM's)", h.foreign)
        } else {
            String::new()
        };
        return check(
            "traffic",
            Status::Ok,
            format!("no other LCM traffic on {} in {:.1} s{foreign}{doctors}", f.url.addr(), h.seconds),
            None,
        );
    }
    // A node name heartbeating from two sockets: two sessions share the port (or a node runs twice).
    let mut by_node: BTreeMap<&str, BTreeSet<SocketAddrV4>> = BTreeMap::new();
    for hb in &h.heartbeats {
        by_node.entry(&hb.node).or_default().insert(hb.from);
    }
    let twice: Vec<String> = by_node
        .iter()
        .filter(|(_, s)| s.len() > 1)
        .map(|(n, s)| format!("node {n:?} heartbeats from {}", addr_list(s.iter())))
        .collect();
    let local = f.local_addrs();
    let senders: Vec<String> = others
        .iter()
        .map(|(a, t)| {
            let here = if local.contains(a.ip()) { " (this host)" } else { "" };
            let chans: Vec<&str> = t.channels.keys().map(String::as_str).collect();
            let lost =
                if t.missing > 0 { format!(", {} missing by sequence", t.missing) } else { String::new() };
            format!(
                "{a}{here}: {} message(s) on {}{lost}",
                t.messages,
                if chans.is_empty() { "(fragments only)".into() } else { chans.join(", ") }
            )
        })
        .collect();
    let summary = format!(
        "{} other sender(s) on {} in {:.1} s: {}{doctors}",
        others.len(),
        f.url.addr(),
        h.seconds,
        senders.join("; ")
    );
    if !twice.is_empty() {
        return check(
            "traffic",
            Status::Fail,
            format!("two sessions on one port, or a node started twice: {}. {summary}", twice.join("; ")),
            move_fix,
        );
    }
    check(
        "traffic",
        Status::Warn,
        format!("{summary}. If they are not this session's nodes, another session shares the port"),
        move_fix,
    )
}

/// One host's clock estimate from the heartbeats of its nodes.
#[derive(Debug, Clone, PartialEq)]
pub struct ClockEstimate {
    pub host: Ipv4Addr,
    pub local: bool,
    pub nodes: BTreeSet<String>,
    pub samples: usize,
    /// max over heartbeats of (publication time on the peer's clock − reception time here), µs:
    /// the peer's offset minus the one-way latency of the fastest sample, so a lower bound.
    pub offset_us: i64,
}

/// Per-host clock offsets estimated from heartbeats, hosts in address order.
pub fn clock_estimates(f: &Facts) -> Vec<ClockEstimate> {
    let local = f.local_addrs();
    let mut m: BTreeMap<Ipv4Addr, ClockEstimate> = BTreeMap::new();
    for hb in f.heard.iter().flat_map(|h| &h.heartbeats) {
        let host = *hb.from.ip();
        let e = m.entry(host).or_insert_with(|| ClockEstimate {
            host,
            local: local.contains(&host),
            nodes: BTreeSet::new(),
            samples: 0,
            offset_us: i64::MIN,
        });
        e.nodes.insert(hb.node.clone());
        e.samples += 1;
        e.offset_us = e.offset_us.max(hb.utime - hb.recv_utime);
    }
    m.into_values().collect()
}

fn clock(f: &Facts) -> Check {
    let Some(h) = &f.heard else {
        return check("clock", Status::Skip, "not listened: the socket could not be opened".into(), None);
    };
    if h.heartbeats.is_empty() {
        return check(
            "clock",
            Status::Skip,
            format!("no heartbeats heard in {:.1} s: no peer clock to compare (run the doctor while a session runs, with --listen 3)", h.seconds),
            None,
        );
    }
    if h.sim_clock {
        return check(
            "clock",
            Status::Skip,
            "the session runs on simulated time (SIM_CLOCK on the bus): heartbeat times are simulated, not host clocks".into(),
            None,
        );
    }
    let est = clock_estimates(f);
    let ms = |us: i64| us as f64 / 1e3;
    let rows: Vec<String> = est
        .iter()
        .map(|e| {
            let nodes: Vec<&str> = e.nodes.iter().map(String::as_str).collect();
            format!(
                "{} ({}nodes {}): {:+.3} ms over {} heartbeat(s)",
                e.host,
                if e.local { "this host; " } else { "" },
                nodes.join(", "),
                ms(e.offset_us),
                e.samples
            )
        })
        .collect();
    let found = format!(
        "peer clock minus this host's, less the one-way latency (a lower bound; on a LAN the latency is well under a millisecond): {}",
        rows.join("; ")
    );
    let off: Vec<&ClockEstimate> =
        est.iter().filter(|e| !e.local && e.offset_us.abs() > f.max_offset_us).collect();
    if off.is_empty() {
        let remote = est.iter().any(|e| !e.local);
        let what =
            if remote { found } else { format!("only this host's nodes are heard (same clock); {found}") };
        return check("clock", Status::Ok, what, None);
    }
    let hosts: Vec<String> = off.iter().map(|e| e.host.to_string()).collect();
    check(
        "clock",
        Status::Warn,
        format!(
            "{} differ from this host by more than {:.1} ms. {found}",
            hosts.join(", "),
            ms(f.max_offset_us)
        ),
        Some(format!(
            "timedatectl set-ntp true   # on {} and this host (or: chronyc makestep where chrony runs)",
            hosts.join(", ")
        )),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const ROUTE_HEAD: &str =
        "Iface\tDestination\tGateway \tFlags\tRefCnt\tUse\tMetric\tMask\t\tMTU\tWindow\tIRTT\n";

    fn ifaces() -> BTreeMap<String, Iface> {
        BTreeMap::from([
            ("lo".into(), Iface { flags: IFF_UP | IFF_LOOPBACK, addrs: vec![Ipv4Addr::LOCALHOST] }),
            ("eth0".into(), Iface { flags: IFF_UP | IFF_MULTICAST, addrs: vec![Ipv4Addr::new(10, 0, 0, 1)] }),
        ])
    }

    fn facts(url: &str) -> Facts {
        Facts {
            url: UdpmUrl::parse(url).unwrap(),
            interfaces: ifaces(),
            routes: parse_proc_route(&format!(
                "{ROUTE_HEAD}lo\t000000E0\t00000000\t0001\t0\t0\t0\t000000F0\t0\t0\t0\n"
            )),
            kernel_route: Ok(Ipv4Addr::LOCALHOST),
            rmem_max: Some(4_194_304),
            rmem_default: Some(212_992),
            rcvbuf_reported: Some(8_388_608),
            self_test: SelfTest::Heard { channel: "CDSP_DOCTOR".into(), sent: 1, rtt_us: 120 },
            heard: Some(Heard { seconds: 1.0, ..Heard::default() }),
            max_offset_us: 20_000,
        }
    }

    fn get(f: &Facts, id: &str) -> Check {
        evaluate(f).into_iter().find(|c| c.id == id).unwrap()
    }

    #[test]
    fn proc_route_rows_parse_and_the_longest_prefix_wins() {
        let text = format!(
            "{ROUTE_HEAD}eth0\t00000000\t0100000A\t0003\t0\t0\t100\t00000000\t0\t0\t0\n\
             eth0\t0000000A\t00000000\t0001\t0\t0\t100\t00FFFFFF\t0\t0\t0\n\
             lo\t000000E0\t00000000\t0001\t0\t0\t0\t000000F0\t0\t0\t0\n\
             down\t0000FFEF\t00000000\t0000\t0\t0\t0\t0000FFFF\t0\t0\t0\n"
        );
        let r = parse_proc_route(&text);
        assert_eq!(r.len(), 3, "the route without RTF_UP is left out");
        assert_eq!(
            (r[0].gateway, r[1].prefix(), r[2].prefix()),
            (Ipv4Addr::new(10, 0, 0, 1), "10.0.0.0/24".into(), "224.0.0.0/4".into())
        );
        assert_eq!(route_for(&r, Ipv4Addr::new(239, 255, 76, 67)).unwrap().iface, "lo");
        assert_eq!(route_for(&r, Ipv4Addr::new(8, 8, 8, 8)).unwrap().prefix(), "0.0.0.0/0");
        assert!(route_for(&r[1..], Ipv4Addr::new(8, 8, 8, 8)).is_none());
    }

    #[test]
    fn all_good_on_one_host() {
        let f = facts("udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304");
        let c = evaluate(&f);
        let st: Vec<(&str, Status)> = c.iter().map(|c| (c.id, c.status)).collect();
        assert_eq!(
            st,
            vec![
                ("url", Status::Ok),
                ("route", Status::Ok),
                ("ttl", Status::Ok),
                ("reach", Status::Skip),
                ("recv_buffer", Status::Ok),
                ("self_test", Status::Ok),
                ("traffic", Status::Ok),
                ("clock", Status::Skip)
            ]
        );
        assert!(c[1].found.contains("dev lo (route 224.0.0.0/4, source 127.0.0.1)"), "{}", c[1].found);
        assert!(c[4].found.contains("got 4194304"), "{}", c[4].found);
    }

    #[test]
    fn no_route_names_the_command_for_one_host_or_the_lan() {
        let mut f = facts("udpm://239.255.76.67:7667?ttl=0");
        f.routes.clear();
        f.kernel_route = Err("connect: Network is unreachable".into());
        let c = get(&f, "route");
        assert_eq!((c.status, c.fix.as_deref()), (Status::Fail, Some("ip route add 224.0.0.0/4 dev lo")));
        f.interfaces.get_mut("lo").unwrap().flags = IFF_LOOPBACK;
        assert_eq!(get(&f, "route").fix.unwrap(), "ip link set lo up && ip route add 224.0.0.0/4 dev lo");
        f.url = f.url.with_ttl(1);
        assert_eq!(get(&f, "route").fix.unwrap(), "ip route add 224.0.0.0/4 dev eth0");
        f.interfaces.remove("eth0");
        assert!(get(&f, "route").fix.unwrap().starts_with("ip route add 224.0.0.0/4 dev IFACE"));
        f.self_test = SelfTest::Error {
            what: "setsockopt(IP_ADD_MEMBERSHIP): No such device".into(),
            errno: libc::ENODEV,
        };
        assert_eq!(get(&f, "self_test").status, Status::Fail);
    }

    #[test]
    fn an_interface_with_multicast_off_fails() {
        let mut f = facts("udpm://239.255.76.67:7667?ttl=1");
        f.routes = parse_proc_route(&format!(
            "{ROUTE_HEAD}eth0\t000000E0\t00000000\t0001\t0\t0\t0\t000000F0\t0\t0\t0\n"
        ));
        f.kernel_route = Ok(Ipv4Addr::new(10, 0, 0, 1));
        assert_eq!(get(&f, "route").status, Status::Ok);
        f.interfaces.get_mut("eth0").unwrap().flags = IFF_UP;
        let c = get(&f, "route");
        assert_eq!((c.status, c.fix.as_deref()), (Status::Fail, Some("ip link set eth0 multicast on")));
    }

    fn sender(ip: [u8; 4], port: u16, channel: &str) -> (SocketAddrV4, SenderTally) {
        let mut t = SenderTally::default();
        t.add(
            &super::super::udpm::parse_datagram(&super::super::udpm::encode_short(0, channel, b"")).unwrap(),
        );
        (SocketAddrV4::new(Ipv4Addr::from(ip), port), t)
    }

    #[test]
    fn ttl_against_where_the_peers_are() {
        let mut f = facts("udpm://239.255.76.67:7667?ttl=0");
        let (a, t) = sender([10, 0, 0, 2], 40000, "JOINT_STATE");
        f.heard.as_mut().unwrap().senders.insert(a, t);
        let c = get(&f, "ttl");
        assert_eq!(c.status, Status::Fail);
        assert!(c.found.contains("10.0.0.2"), "{}", c.found);
        assert_eq!(c.fix.unwrap(), "--lcm-url 'udpm://239.255.76.67:7667?ttl=1'");
        f.url = f.url.with_ttl(1);
        let c = get(&f, "ttl");
        assert_eq!(c.status, Status::Warn, "ttl=1 but routed via lo: {}", c.found);
        assert_eq!(c.fix.unwrap(), "ip route replace 224.0.0.0/4 dev eth0");
        f.routes = parse_proc_route(&format!(
            "{ROUTE_HEAD}eth0\t000000E0\t00000000\t0001\t0\t0\t0\t000000F0\t0\t0\t0\n"
        ));
        assert_eq!(get(&f, "ttl").status, Status::Ok);
        f.url = f.url.with_ttl(4);
        assert_eq!(get(&f, "ttl").status, Status::Warn);
    }

    #[test]
    fn receive_buffers_against_rmem_max() {
        let mut f = facts("udpm://239.255.76.67:7667?ttl=0&recv_buf_size=8388608");
        let c = get(&f, "recv_buffer");
        assert_eq!((c.status, c.fix.as_deref()), (Status::Fail, Some("sysctl -w net.core.rmem_max=8388608")));
        assert!(
            c.found.contains("net.core.rmem_max is 4194304") && c.found.contains("got 4194304"),
            "{}",
            c.found
        );
        f.url = f.url.with_recv_buf(1 << 20);
        assert_eq!(get(&f, "recv_buffer").status, Status::Ok);
        f.url.recv_buf_size = None;
        let c = get(&f, "recv_buffer");
        assert_eq!(c.status, Status::Warn);
        assert!(c.found.contains("212992"), "{}", c.found);
        assert_eq!(c.fix.unwrap(), "--lcm-url 'udpm://239.255.76.67:7667?ttl=0&recv_buf_size=4194304'");
        f.rmem_max = Some(212_992);
        assert!(get(&f, "recv_buffer").fix.unwrap().starts_with("sysctl -w net.core.rmem_max=4194304 && "));
    }

    #[test]
    fn other_senders_warn_and_a_node_heartbeating_twice_fails() {
        let mut f = facts("udpm://239.255.76.67:7667?ttl=0");
        let (a, t) = sender([127, 0, 0, 1], 40000, "HEARTBEAT_TRAINER");
        let h = f.heard.as_mut().unwrap();
        h.senders.insert(a, t);
        let c = get(&f, "traffic");
        assert_eq!(c.status, Status::Warn);
        assert!(
            c.found.contains("127.0.0.1:40000 (this host): 1 message(s) on HEARTBEAT_TRAINER"),
            "{}",
            c.found
        );
        assert!(c.fix.unwrap().contains("udpm://239.255.76.67:7669?ttl=0"));
        let hb = |port| HeartbeatSeen {
            from: SocketAddrV4::new(Ipv4Addr::LOCALHOST, port),
            channel: "HEARTBEAT_TRAINER".into(),
            node: "trainer".into(),
            utime: 1_000,
            recv_utime: 1_100,
        };
        let h = f.heard.as_mut().unwrap();
        h.heartbeats = vec![hb(40000), hb(40001)];
        let c = get(&f, "traffic");
        assert_eq!(c.status, Status::Fail);
        assert!(
            c.found.contains("node \"trainer\" heartbeats from 127.0.0.1:40000 and 127.0.0.1:40001"),
            "{}",
            c.found
        );
    }

    #[test]
    fn clock_offsets_are_the_best_sample_per_host() {
        let mut f = facts("udpm://239.255.76.67:7667?ttl=1");
        let hb = |ip: [u8; 4], node: &str, utime, recv_utime| HeartbeatSeen {
            from: SocketAddrV4::new(Ipv4Addr::from(ip), 5000),
            channel: format!("HEARTBEAT_{}", node.to_uppercase()),
            node: node.into(),
            utime,
            recv_utime,
        };
        f.heard.as_mut().unwrap().heartbeats = vec![
            hb([10, 0, 0, 2], "trainer", 1_050_000, 1_000_400),
            hb([10, 0, 0, 2], "generator", 2_050_000, 2_000_100),
            hb([10, 0, 0, 1], "driver", 3_000_000, 3_000_200),
        ];
        let e = clock_estimates(&f);
        assert_eq!(e.len(), 2);
        assert_eq!((e[0].host, e[0].local, e[0].offset_us), (Ipv4Addr::new(10, 0, 0, 1), true, -200));
        assert_eq!((e[1].samples, e[1].offset_us), (2, 49_900));
        let c = get(&f, "clock");
        assert_eq!(c.status, Status::Warn);
        assert!(c.found.contains("10.0.0.2 (nodes generator, trainer): +49.900 ms over 2"), "{}", c.found);
        f.max_offset_us = 60_000;
        assert_eq!(get(&f, "clock").status, Status::Ok);
        f.heard.as_mut().unwrap().sim_clock = true;
        assert_eq!(get(&f, "clock").status, Status::Skip);
    }

    #[test]
    fn hellos_from_doctors_on_other_hosts_tell_one_way_from_both_ways() {
        let heard = BTreeSet::from([Ipv4Addr::new(10, 0, 0, 1), Ipv4Addr::new(10, 0, 0, 3)]);
        assert_eq!(parse_hello(&hello_payload(&heard)), Some(heard));
        assert_eq!(parse_hello(&hello_payload(&BTreeSet::new())), Some(BTreeSet::new()));
        assert_eq!(parse_hello(b"cdsp doctor pid 1 t 2"), None);

        let mut f = facts("udpm://239.255.76.67:7667?ttl=1");
        let peer = |ip: [u8; 4]| SocketAddrV4::new(Ipv4Addr::from(ip), 4000);
        let h = f.heard.as_mut().unwrap();
        h.doctors.insert(peer([10, 0, 0, 2]), PeerDoctor { hellos: 5, hears_us: true });
        h.doctors.insert(peer([127, 0, 0, 1]), PeerDoctor { hellos: 5, hears_us: false });
        let c = get(&f, "reach");
        assert_eq!((c.status, c.found.as_str()), (Status::Ok, "both directions work with 10.0.0.2"));
        let h = f.heard.as_mut().unwrap();
        h.doctors.insert(peer([10, 0, 0, 3]), PeerDoctor { hellos: 5, hears_us: false });
        h.doctors.insert(peer([10, 0, 0, 4]), PeerDoctor { hellos: 1, hears_us: false });
        let c = get(&f, "reach");
        assert_eq!(c.status, Status::Fail);
        assert!(
            c.found.contains("one way only: this host hears 10.0.0.3, but 10.0.0.3 does not hear this host"),
            "{}",
            c.found
        );
        assert!(c.found.contains("10.0.0.4 heard too briefly"), "{}", c.found);
        assert!(c.fix.unwrap().starts_with("ip route get 239.255.76.67   # on 10.0.0.3"));
        f.url = f.url.with_ttl(0);
        assert_eq!(get(&f, "reach").fix.unwrap(), "--lcm-url 'udpm://239.255.76.67:7667?ttl=1'");
        f.heard.as_mut().unwrap().doctors.retain(|a, _| a.ip().octets()[3] != 3);
        assert_eq!(get(&f, "reach").status, Status::Warn);
    }

    #[test]
    fn other_doctors_are_not_another_session() {
        let mut f = facts("udpm://239.255.76.67:7667?ttl=1");
        let (a, t) = sender([10, 0, 0, 2], 40000, "CDSP_DOCTOR");
        f.heard.as_mut().unwrap().senders.insert(a, t);
        let c = get(&f, "traffic");
        assert_eq!(c.status, Status::Ok);
        assert!(c.found.ends_with("(and 1 other cdsp doctor(s))"), "{}", c.found);
    }

    #[test]
    fn unknown_url_parameters_warn() {
        let f = facts("udpm://239.255.76.67:7667?ttl=0&ttl0=1");
        let c = get(&f, "url");
        assert_eq!(
            (c.status, c.fix.as_deref()),
            (Status::Warn, Some("--lcm-url 'udpm://239.255.76.67:7667?ttl=0'"))
        );
    }
}
