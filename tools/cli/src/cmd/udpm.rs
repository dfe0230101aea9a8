//! LCM's udpm transport seen from outside LCM: the URL, the datagram format, and multicast
//! sockets opened the way LCM 1.3.1 opens them, so that `cdsp doctor` can test exactly what a
//! node will meet (and hear every datagram of a session with its sender's address).
//!
//! A URL `udpm://GROUP:PORT?ttl=T&recv_buf_size=B` (LCM's defaults: 239.255.76.67:7667, ttl 0,
//! the kernel's default buffer). A short message is one datagram `"LC02", u32 sequence, channel,
//! NUL, payload`; a long one is fragments `"LC03", u32 sequence, u32 message size, u32 fragment
//! offset, u16 fragment number, u16 fragment count`, the first carrying the channel and NUL.
//! LCM's receive socket: `SO_REUSEADDR`, `SO_RCVBUF` = `recv_buf_size` when given, bound to
//! GROUP:PORT, `IP_ADD_MEMBERSHIP` on any interface. Its send socket: unbound (an ephemeral
//! source port, which tells LCM instances apart), `IP_MULTICAST_TTL`, `IP_MULTICAST_LOOP` on.
//!
//! ```no_run
//! use crate::cmd::udpm;
//! let url = udpm::UdpmUrl::parse("udpm://239.255.76.67:7667?ttl=1").unwrap();
//! assert_eq!((url.port, url.ttl, url.recv_buf_size), (7667, 1, None));
//! let d = udpm::encode_short(7, "PING", b"x");
//! assert_eq!(udpm::parse_datagram(&d).unwrap().channel.as_deref(), Some("PING"));
//! ```

use std::collections::BTreeMap;
use std::net::{Ipv4Addr, SocketAddrV4};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

/// LCM's default group and port (an empty `udpm://` network).
pub const DEFAULT_GROUP: Ipv4Addr = Ipv4Addr::new(239, 255, 76, 67);
/// LCM's default port.
pub const DEFAULT_PORT: u16 = 7667;
/// Magic of a one-datagram message, "LC02".
pub const MAGIC_SHORT: u32 = 0x4C43_3032;
/// Magic of a fragment, "LC03".
pub const MAGIC_LONG: u32 = 0x4C43_3033;

/// A parsed `udpm://` URL.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UdpmUrl {
    /// The multicast group.
    pub group: Ipv4Addr,
    /// The UDP port.
    pub port: u16,
    /// Multicast TTL: 0 keeps datagrams on this host, 1 on the LAN segment.
    pub ttl: u8,
    /// The `SO_RCVBUF` LCM asks for, if the URL sets one (0 means the kernel default, as in LCM).
    pub recv_buf_size: Option<u64>,
    /// Parameters LCM does not know (it warns and ignores them), in URL order.
    pub unknown: Vec<String>,
}

/// Why a string is not a udpm URL LCM would accept.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("LCM URL {url:?}: {why}")]
pub struct UrlError {
    pub url: String,
    pub why: String,
}

impl UdpmUrl {
    /// Parses `url`, with LCM's defaults for what it leaves out.
    pub fn parse(url: &str) -> Result<Self, UrlError> {
        let bad = |why: String| UrlError { url: url.to_string(), why };
        let rest = url.strip_prefix("udpm://").ok_or_else(|| {
            let provider = url.split("://").next().unwrap_or(url);
            bad(format!(
                "the {provider:?} provider: this command needs udpm:// (multicast between processes and \
                 hosts; memq:// lives inside one process, a log is read with `cdsp log cat`); \
                 {provider}:// is not one"
            ))
        })?;
        let (net, query) = rest.split_once('?').unwrap_or((rest, ""));
        let (mut group, mut port) = (DEFAULT_GROUP, DEFAULT_PORT);
        if !net.is_empty() {
            let (g, p) = net.split_once(':').unwrap_or((net, ""));
            group = g.parse().map_err(|_| bad(format!("{g:?} is not an IPv4 address")))?;
            if !p.is_empty() {
                port = p.parse().map_err(|_| bad(format!("port {p:?} is not a port (0 to 65535)")))?;
            }
        }
        if !group.is_multicast() {
            return Err(bad(format!(
                "{group} is not an IPv4 multicast group (224.0.0.0 to 239.255.255.255)"
            )));
        }
        let mut u = UdpmUrl { group, port, ttl: 0, recv_buf_size: None, unknown: Vec::new() };
        for kv in query.split('&').filter(|s| !s.is_empty()) {
            let (k, v) = kv.split_once('=').unwrap_or((kv, ""));
            match k {
                "ttl" => u.ttl = v.parse().map_err(|_| bad(format!("ttl={v:?} is not 0 to 255")))?,
                "recv_buf_size" => {
                    let n: u64 =
                        v.parse().map_err(|_| bad(format!("recv_buf_size={v:?} is not a byte count")))?;
                    if n > i32::MAX as u64 {
                        return Err(bad(format!("recv_buf_size={n} does not fit LCM's int")));
                    }
                    u.recv_buf_size = (n > 0).then_some(n);
                }
                _ => u.unknown.push(kv.to_string()),
            }
        }
        Ok(u)
    }

    /// The URL with another TTL (for fix commands).
    pub fn with_ttl(&self, ttl: u8) -> Self {
        Self { ttl, ..self.clone() }
    }

    /// The URL with another port.
    pub fn with_port(&self, port: u16) -> Self {
        Self { port, ..self.clone() }
    }

    /// The URL with a receive buffer.
    pub fn with_recv_buf(&self, bytes: u64) -> Self {
        Self { recv_buf_size: Some(bytes), ..self.clone() }
    }

    /// The group and port.
    pub fn addr(&self) -> SocketAddrV4 {
        SocketAddrV4::new(self.group, self.port)
    }
}

impl std::fmt::Display for UdpmUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "udpm://{}:{}?ttl={}", self.group, self.port, self.ttl)?;
        if let Some(b) = self.recv_buf_size {
            write!(f, "&recv_buf_size={b}")?;
        }
        for u in &self.unknown {
            write!(f, "&{u}")?;
        }
        Ok(())
    }
}

/// The header of one udpm datagram.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Datagram {
    /// The sender's message counter (all channels of one LCM instance).
    pub sequence: u32,
    /// `(fragment number, fragment count)` for an LC03 fragment.
    pub fragment: Option<(u16, u16)>,
    /// The channel (a short message, or a message's first fragment).
    pub channel: Option<String>,
    /// Where the payload starts in the datagram.
    pub payload_at: usize,
}

/// Parses a datagram's header; `None` for anything that is not LC02/LC03 (LCM drops those too).
pub fn parse_datagram(d: &[u8]) -> Option<Datagram> {
    let u32_at = |i: usize| d.get(i..i + 4).map(|b| u32::from_be_bytes(b.try_into().expect("4")));
    let u16_at = |i: usize| d.get(i..i + 2).map(|b| u16::from_be_bytes(b.try_into().expect("2")));
    let channel_at = |at: usize| -> Option<(String, usize)> {
        let rest = d.get(at..)?;
        let nul = rest.iter().position(|&b| b == 0)?;
        let name = std::str::from_utf8(&rest[..nul]).ok()?;
        (name.len() <= nodes::lcm::MAX_CHANNEL_LEN).then(|| (name.to_string(), at + nul + 1))
    };
    let sequence = u32_at(4)?;
    match u32_at(0)? {
        MAGIC_SHORT => {
            let (channel, payload_at) = channel_at(8)?;
            Some(Datagram { sequence, fragment: None, channel: Some(channel), payload_at })
        }
        MAGIC_LONG => {
            let (no, count) = (u16_at(16)?, u16_at(18)?);
            if count == 0 || no >= count {
                return None;
            }
            let (channel, payload_at) = if no == 0 {
                let (c, at) = channel_at(20)?;
                (Some(c), at)
            } else {
                (None, 20)
            };
            Some(Datagram { sequence, fragment: Some((no, count)), channel, payload_at })
        }
        _ => None,
    }
}

/// One short (LC02) datagram, as LCM sends a message under 1400 bytes.
pub fn encode_short(sequence: u32, channel: &str, payload: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(9 + channel.len() + payload.len());
    v.extend_from_slice(&MAGIC_SHORT.to_be_bytes());
    v.extend_from_slice(&sequence.to_be_bytes());
    v.extend_from_slice(channel.as_bytes());
    v.push(0);
    v.extend_from_slice(payload);
    v
}

/// What LCM instances sent, per sender: the messages seen and the sequence numbers missing.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SenderTally {
    pub datagrams: u64,
    /// Distinct sequence numbers seen (messages, complete or not).
    pub messages: u64,
    /// Sequence numbers between the first and last seen that never arrived.
    pub missing: u64,
    /// Messages per channel (from short datagrams and first fragments).
    pub channels: BTreeMap<String, u64>,
    seqs: std::collections::BTreeSet<u32>,
}

impl SenderTally {
    /// Counts one datagram.
    pub fn add(&mut self, d: &Datagram) {
        self.datagrams += 1;
        if self.seqs.insert(d.sequence) {
            self.messages += 1;
        }
        if let Some(c) = &d.channel {
            *self.channels.entry(c.clone()).or_default() += 1;
        }
        let (Some(first), Some(last)) = (self.seqs.first(), self.seqs.last()) else { return };
        self.missing = (last.wrapping_sub(*first) as u64 + 1).saturating_sub(self.seqs.len() as u64);
    }
}

/// A datagram as received: bytes, sender, kernel receive time (µs since the epoch).
#[derive(Debug, Clone)]
pub struct Received {
    pub from: SocketAddrV4,
    pub recv_utime: i64,
    pub bytes: Vec<u8>,
}

/// A failed socket call: which, and errno's text.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{call}: {error}")]
pub struct SockError {
    pub call: &'static str,
    pub error: String,
    /// The errno, for callers that tell causes apart (ENODEV: no multicast route).
    pub errno: i32,
}

fn last_error(call: &'static str) -> SockError {
    let e = std::io::Error::last_os_error();
    SockError { call, error: e.to_string(), errno: e.raw_os_error().unwrap_or(0) }
}

fn sockaddr(a: SocketAddrV4) -> libc::sockaddr_in {
    // SAFETY: sockaddr_in is plain old data; all-zero is a valid value.
    let mut s: libc::sockaddr_in = unsafe { std::mem::zeroed() };
    s.sin_family = libc::AF_INET as libc::sa_family_t;
    s.sin_port = a.port().to_be();
    s.sin_addr = libc::in_addr { s_addr: u32::from(*a.ip()).to_be() };
    s
}

fn from_sockaddr(s: &libc::sockaddr_in) -> SocketAddrV4 {
    SocketAddrV4::new(Ipv4Addr::from(u32::from_be(s.sin_addr.s_addr)), u16::from_be(s.sin_port))
}

fn udp_socket() -> Result<OwnedFd, SockError> {
    // SAFETY: plain socket(2) call; the descriptor is owned from here on.
    let fd = unsafe { libc::socket(libc::AF_INET, libc::SOCK_DGRAM | libc::SOCK_CLOEXEC, 0) };
    if fd < 0 {
        return Err(last_error("socket"));
    }
    // SAFETY: fd is a fresh descriptor nobody else owns.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

fn setsockopt<T>(fd: &OwnedFd, level: i32, name: i32, v: &T, call: &'static str) -> Result<(), SockError> {
    // SAFETY: v points to a live T of the size passed.
    let r = unsafe {
        libc::setsockopt(
            fd.as_raw_fd(),
            level,
            name,
            v as *const T as *const libc::c_void,
            std::mem::size_of::<T>() as libc::socklen_t,
        )
    };
    if r < 0 {
        return Err(last_error(call));
    }
    Ok(())
}

fn getsockopt_int(fd: &OwnedFd, level: i32, name: i32, call: &'static str) -> Result<i32, SockError> {
    let mut v: libc::c_int = 0;
    let mut len = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
    // SAFETY: v and len are live and sized for an int option.
    let r = unsafe {
        libc::getsockopt(fd.as_raw_fd(), level, name, &mut v as *mut _ as *mut libc::c_void, &mut len)
    };
    if r < 0 {
        return Err(last_error(call));
    }
    Ok(v)
}

fn join(fd: &OwnedFd, group: Ipv4Addr) -> Result<(), SockError> {
    let mreq = libc::ip_mreq {
        imr_multiaddr: libc::in_addr { s_addr: u32::from(group).to_be() },
        imr_interface: libc::in_addr { s_addr: libc::INADDR_ANY },
    };
    setsockopt(fd, libc::IPPROTO_IP, libc::IP_ADD_MEMBERSHIP, &mreq, "setsockopt(IP_ADD_MEMBERSHIP)")
}

/// Where the kernel would send a datagram to `to`: the source address it picks, or the error of
/// `connect(2)` (LCM's own connectivity test: `ENETUNREACH` when there is no route).
pub fn route_source(to: SocketAddrV4) -> Result<Ipv4Addr, SockError> {
    let fd = udp_socket()?;
    let sa = sockaddr(to);
    // SAFETY: sa is a valid sockaddr_in of the size passed.
    let r = unsafe {
        libc::connect(
            fd.as_raw_fd(),
            &sa as *const _ as *const libc::sockaddr,
            std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t,
        )
    };
    if r < 0 {
        return Err(last_error("connect"));
    }
    Ok(*local_addr(&fd)?.ip())
}

fn local_addr(fd: &OwnedFd) -> Result<SocketAddrV4, SockError> {
    // SAFETY: zeroed sockaddr_in is valid; getsockname fills at most len bytes.
    let mut sa: libc::sockaddr_in = unsafe { std::mem::zeroed() };
    let mut len = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
    let r = unsafe { libc::getsockname(fd.as_raw_fd(), &mut sa as *mut _ as *mut libc::sockaddr, &mut len) };
    if r < 0 {
        return Err(last_error("getsockname"));
    }
    Ok(from_sockaddr(&sa))
}

/// LCM's receive socket for a URL.
pub struct Receiver {
    fd: OwnedFd,
    /// `SO_RCVBUF` as the kernel reports it after LCM's request (twice the usable bytes).
    pub rcvbuf_reported: i32,
}

impl Receiver {
    /// Opens and joins as LCM does; the receive buffer is asked for only when the URL sets one.
    pub fn open(url: &UdpmUrl) -> Result<Self, SockError> {
        let fd = udp_socket()?;
        let one: libc::c_int = 1;
        setsockopt(&fd, libc::SOL_SOCKET, libc::SO_REUSEADDR, &one, "setsockopt(SO_REUSEADDR)")?;
        if let Some(b) = url.recv_buf_size {
            let b = b as libc::c_int;
            setsockopt(&fd, libc::SOL_SOCKET, libc::SO_RCVBUF, &b, "setsockopt(SO_RCVBUF)")?;
        }
        let rcvbuf_reported =
            getsockopt_int(&fd, libc::SOL_SOCKET, libc::SO_RCVBUF, "getsockopt(SO_RCVBUF)")?;
        setsockopt(&fd, libc::SOL_SOCKET, libc::SO_TIMESTAMP, &one, "setsockopt(SO_TIMESTAMP)")?;
        let sa = sockaddr(url.addr());
        // SAFETY: sa is a valid sockaddr_in of the size passed.
        let r = unsafe {
            libc::bind(
                fd.as_raw_fd(),
                &sa as *const _ as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(last_error("bind"));
        }
        join(&fd, url.group)?;
        Ok(Self { fd, rcvbuf_reported })
    }

    /// The next datagram within `timeout`, or `None`.
    pub fn recv(&self, timeout: Duration) -> Result<Option<Received>, SockError> {
        let mut pfd = libc::pollfd { fd: self.fd.as_raw_fd(), events: libc::POLLIN, revents: 0 };
        let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
        // SAFETY: one valid pollfd.
        let r = unsafe { libc::poll(&mut pfd, 1, ms) };
        if r < 0 {
            let e = last_error("poll");
            return if e.errno == libc::EINTR { Ok(None) } else { Err(e) };
        }
        if r == 0 {
            return Ok(None);
        }
        let mut buf = vec![0u8; 65_536];
        // SAFETY: zeroed sockaddr_in and msghdr are valid; the pointers below outlive recvmsg.
        let mut from: libc::sockaddr_in = unsafe { std::mem::zeroed() };
        let mut iov = libc::iovec { iov_base: buf.as_mut_ptr() as *mut libc::c_void, iov_len: buf.len() };
        let mut control = [0u64; 8];
        let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
        msg.msg_name = &mut from as *mut _ as *mut libc::c_void;
        msg.msg_namelen = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
        msg.msg_iov = &mut iov;
        msg.msg_iovlen = 1;
        msg.msg_control = control.as_mut_ptr() as *mut libc::c_void;
        msg.msg_controllen = std::mem::size_of_val(&control) as _;
        // SAFETY: msg describes live buffers.
        let n = unsafe { libc::recvmsg(self.fd.as_raw_fd(), &mut msg, 0) };
        if n < 0 {
            return Err(last_error("recvmsg"));
        }
        buf.truncate(n as usize);
        let mut recv_utime = nodes::runtime::live::wall_utime();
        // SAFETY: CMSG_* walk the control buffer recvmsg filled, within msg_controllen.
        unsafe {
            let mut c = libc::CMSG_FIRSTHDR(&msg);
            while !c.is_null() {
                if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SCM_TIMESTAMP {
                    let tv = std::ptr::read_unaligned(libc::CMSG_DATA(c) as *const libc::timeval);
                    recv_utime = tv.tv_sec * 1_000_000 + tv.tv_usec;
                }
                c = libc::CMSG_NXTHDR(&msg, c);
            }
        }
        Ok(Some(Received { from: from_sockaddr(&from), recv_utime, bytes: buf }))
    }
}

/// LCM's send socket for a URL.
pub struct Sender {
    fd: OwnedFd,
    to: SocketAddrV4,
}

impl Sender {
    /// Opens as LCM does: TTL from the URL, loopback on, joined to the group.
    pub fn open(url: &UdpmUrl) -> Result<Self, SockError> {
        let fd = udp_socket()?;
        let ttl = url.ttl as libc::c_int;
        setsockopt(&fd, libc::IPPROTO_IP, libc::IP_MULTICAST_TTL, &ttl, "setsockopt(IP_MULTICAST_TTL)")?;
        let one: libc::c_int = 1;
        setsockopt(&fd, libc::IPPROTO_IP, libc::IP_MULTICAST_LOOP, &one, "setsockopt(IP_MULTICAST_LOOP)")?;
        join(&fd, url.group)?;
        Ok(Self { fd, to: url.addr() })
    }

    /// Sends one datagram to the group.
    pub fn send(&self, datagram: &[u8]) -> Result<(), SockError> {
        let sa = sockaddr(self.to);
        // SAFETY: datagram and sa are live for the call.
        let r = unsafe {
            libc::sendto(
                self.fd.as_raw_fd(),
                datagram.as_ptr() as *const libc::c_void,
                datagram.len(),
                0,
                &sa as *const _ as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t,
            )
        };
        if r < 0 {
            return Err(last_error("sendto"));
        }
        Ok(())
    }

    /// The local port (known after the first send): how receivers tell this sender apart.
    pub fn port(&self) -> Option<u16> {
        local_addr(&self.fd).ok().map(|a| a.port()).filter(|&p| p != 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_take_lcms_defaults_and_refuse_what_lcm_would_not_open() {
        let u = UdpmUrl::parse("udpm://").unwrap();
        assert_eq!((u.group, u.port, u.ttl, u.recv_buf_size), (DEFAULT_GROUP, 7667, 0, None));
        let u = UdpmUrl::parse("udpm://239.1.2.3:9000?ttl=1&recv_buf_size=4194304&foo=1").unwrap();
        assert_eq!((u.group, u.port, u.ttl), (Ipv4Addr::new(239, 1, 2, 3), 9000, 1));
        assert_eq!((u.recv_buf_size, u.unknown.clone()), (Some(4_194_304), vec!["foo=1".to_string()]));
        assert_eq!(u.to_string(), "udpm://239.1.2.3:9000?ttl=1&recv_buf_size=4194304&foo=1");
        assert_eq!(UdpmUrl::parse("udpm://239.1.2.3").unwrap().port, 7667);
        for (bad, why) in [
            ("memq://", "memq:// is not one"),
            ("udpm://10.0.0.1:7667", "not an IPv4 multicast group"),
            ("udpm://239.1.2.3:70000", "not a port"),
            ("udpm://239.1.2.3:7667?ttl=300", "ttl=\"300\""),
            ("udpm://x:1", "not an IPv4"),
        ] {
            let e = UdpmUrl::parse(bad).unwrap_err().to_string();
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn datagrams_parse_short_and_fragments_and_refuse_junk() {
        let d = parse_datagram(&encode_short(42, "HEARTBEAT_X", b"abc")).unwrap();
        assert_eq!((d.sequence, d.fragment, d.channel.as_deref()), (42, None, Some("HEARTBEAT_X")));
        assert_eq!(d.payload_at, 8 + 12);
        let mut f = Vec::new();
        f.extend_from_slice(&MAGIC_LONG.to_be_bytes());
        f.extend_from_slice(&9u32.to_be_bytes());
        f.extend_from_slice(&5000u32.to_be_bytes());
        f.extend_from_slice(&0u32.to_be_bytes());
        f.extend_from_slice(&0u16.to_be_bytes());
        f.extend_from_slice(&4u16.to_be_bytes());
        f.extend_from_slice(b"BIG\0data");
        let d = parse_datagram(&f).unwrap();
        assert_eq!((d.sequence, d.fragment, d.channel.as_deref()), (9, Some((0, 4)), Some("BIG")));
        f[16..18].copy_from_slice(&2u16.to_be_bytes());
        let d = parse_datagram(&f).unwrap();
        assert_eq!((d.fragment, d.channel, d.payload_at), (Some((2, 4)), None, 20));
        f[16..18].copy_from_slice(&4u16.to_be_bytes());
        assert_eq!(parse_datagram(&f), None, "fragment number past the count");
        assert_eq!(parse_datagram(b"LC02"), None);
        assert_eq!(parse_datagram(b"XXXXxxxxCH\0"), None);
        assert_eq!(parse_datagram(b"LC02\0\0\0\x01NO_NUL"), None);
    }

    #[test]
    fn tallies_count_messages_and_sequence_gaps() {
        let mut t = SenderTally::default();
        for s in [3u32, 4, 4, 7] {
            t.add(&parse_datagram(&encode_short(s, "A", b"")).unwrap());
        }
        assert_eq!((t.datagrams, t.messages, t.missing), (4, 3, 2));
        assert_eq!(t.channels["A"], 4);
    }
}
