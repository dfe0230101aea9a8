//! The spy's own udpm socket and the thread that drains it.
//!
//! The socket is bound with SO_REUSEADDR to the session's port and joined to its multicast
//! group, like every LCM receiver on the host, so the kernel hands it a copy of every datagram
//! of the session, with the sender's address and port. A dedicated thread does nothing but
//! `recvmsg` into a fresh buffer, stamp the time and pass the datagram on, so a slow screen
//! never backs the socket up; the receive buffer is made large (SO_RCVBUFFORCE as root, else
//! up to `net.core.rmem_max`), and SO_RXQ_OVFL makes the kernel report how many datagrams it
//! dropped because that buffer was full, which the spy shows.
//!
//! ```text
//! let url = UdpmUrl::parse("udpm://239.255.76.67:7667?ttl=0")?;
//! let state = Arc::new(ReceiverState::default());
//! spawn_receiver(open(&url, 16 << 20)?, Instant::now(), tx, state.clone())?;
//! ```

use anyhow::Context as _;
use socket2::{Domain, Protocol, Socket, Type};
use spy_core::Stamp;
use std::net::{Ipv4Addr, SocketAddr, SocketAddrV4};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// LCM's default URL (what `lcm_create(NULL)` uses when `LCM_DEFAULT_URL` is unset).
pub const LCM_DEFAULT_URL: &str = "udpm://239.255.76.67:7667?ttl=0";

/// The session URL, parsed as the doctor parses it (one parser of LCM's udpm URLs).
pub use crate::cmd::udpm::UdpmUrl;

/// A bound, joined socket and what the kernel granted it.
pub struct SpySocket {
    socket: Socket,
    /// The receive buffer the kernel reports (Linux reports twice what it books for data).
    pub recv_buffer: usize,
}

fn set_int_opt(fd: i32, level: i32, name: i32, value: i32) -> std::io::Result<()> {
    // SAFETY: setsockopt with a pointer to a live i32 and its size.
    let r = unsafe {
        libc::setsockopt(
            fd,
            level,
            name,
            &value as *const i32 as *const libc::c_void,
            std::mem::size_of::<i32>() as libc::socklen_t,
        )
    };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Binds to `url`'s port with SO_REUSEADDR, joins its group and asks for a receive buffer of
/// `want` bytes (or the URL's `recv_buf_size`, if larger).
pub fn open(url: &UdpmUrl, want: usize) -> anyhow::Result<SpySocket> {
    let socket =
        Socket::new(Domain::IPV4, Type::DGRAM, Some(Protocol::UDP)).context("creating a UDP socket")?;
    socket.set_reuse_address(true).context("SO_REUSEADDR")?;
    let want = want.max(url.recv_buf_size.unwrap_or(0) as usize).min(i32::MAX as usize);
    let fd = socket.as_raw_fd();
    if set_int_opt(fd, libc::SOL_SOCKET, libc::SO_RCVBUFFORCE, want as i32).is_err() {
        // Not root: the kernel caps SO_RCVBUF at net.core.rmem_max.
        socket.set_recv_buffer_size(want).context("SO_RCVBUF")?;
    }
    set_int_opt(fd, libc::SOL_SOCKET, libc::SO_RXQ_OVFL, 1).context("SO_RXQ_OVFL")?;
    let bind = SocketAddrV4::new(Ipv4Addr::UNSPECIFIED, url.port);
    socket.bind(&bind.into()).with_context(|| format!("binding UDP port {}", url.port))?;
    socket.join_multicast_v4(&url.group, &Ipv4Addr::UNSPECIFIED).with_context(|| {
        format!(
            "joining multicast group {} (is there a multicast route? `ip route add 224.0.0.0/4 dev lo`)",
            url.group
        )
    })?;
    socket.set_read_timeout(Some(Duration::from_millis(100))).context("SO_RCVTIMEO")?;
    let recv_buffer = socket.recv_buffer_size().unwrap_or(0);
    Ok(SpySocket { socket, recv_buffer })
}

/// One datagram as received.
pub struct Received {
    pub at: Stamp,
    pub from: SocketAddr,
    pub data: Vec<u8>,
}

/// What the receive thread shares with the rest of the spy.
#[derive(Default)]
pub struct ReceiverState {
    pub stop: AtomicBool,
    /// Datagrams the kernel dropped because the spy's receive buffer was full (SO_RXQ_OVFL).
    pub kernel_drops: AtomicU64,
    pub errors: AtomicU64,
}

/// Starts the thread that receives into `tx` until `state.stop` is set. Times are µs since
/// `origin`.
pub fn spawn_receiver(
    sock: SpySocket,
    origin: Instant,
    tx: crossbeam_channel::Sender<Received>,
    state: Arc<ReceiverState>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new().name("spy-recv".into()).spawn(move || {
        let fd = sock.socket.as_raw_fd();
        let mut buf = vec![0u8; 65_536];
        // Room for one SO_RXQ_OVFL control message (a u32), aligned.
        let mut control = [0u64; 8];
        while !state.stop.load(Ordering::Relaxed) {
            match recv_one(fd, &mut buf, &mut control) {
                Ok((n, from, drops)) => {
                    let at = Stamp(origin.elapsed().as_micros() as i64);
                    if let Some(d) = drops {
                        state.kernel_drops.store(d as u64, Ordering::Relaxed);
                    }
                    if tx.send(Received { at, from, data: buf[..n].to_vec() }).is_err() {
                        return;
                    }
                }
                Err(e)
                    if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(_) => {
                    state.errors.fetch_add(1, Ordering::Relaxed);
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
        }
    })
}

/// One `recvmsg`: length, source, and the kernel's cumulative drop count if it sent one.
fn recv_one(
    fd: i32,
    buf: &mut [u8],
    control: &mut [u64; 8],
) -> std::io::Result<(usize, SocketAddr, Option<u32>)> {
    let mut addr: libc::sockaddr_in = unsafe { std::mem::zeroed() };
    let mut iov = libc::iovec { iov_base: buf.as_mut_ptr() as *mut libc::c_void, iov_len: buf.len() };
    // SAFETY: a zeroed msghdr is valid; every pointer below outlives the call.
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_name = &mut addr as *mut libc::sockaddr_in as *mut libc::c_void;
    msg.msg_namelen = std::mem::size_of::<libc::sockaddr_in>() as libc::socklen_t;
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.as_mut_ptr() as *mut libc::c_void;
    msg.msg_controllen = std::mem::size_of_val(control) as _;
    // SAFETY: fd is our socket; msg points at live buffers of the stated sizes.
    let n = unsafe { libc::recvmsg(fd, &mut msg, 0) };
    if n < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let mut drops = None;
    // SAFETY: the CMSG_* macros walk the control buffer the kernel filled, within controllen.
    unsafe {
        let mut c = libc::CMSG_FIRSTHDR(&msg);
        while !c.is_null() {
            if (*c).cmsg_level == libc::SOL_SOCKET && (*c).cmsg_type == libc::SO_RXQ_OVFL {
                drops = Some(std::ptr::read_unaligned(libc::CMSG_DATA(c) as *const u32));
            }
            c = libc::CMSG_NXTHDR(&msg, c);
        }
    }
    let from = SocketAddr::V4(SocketAddrV4::new(
        Ipv4Addr::from(u32::from_be(addr.sin_addr.s_addr)),
        u16::from_be(addr.sin_port),
    ));
    Ok((n as usize, from, drops))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_parse_with_lcms_defaults_and_refuse_other_providers() {
        let u = UdpmUrl::parse("udpm://239.255.76.67:7851?ttl=0&recv_buf_size=4194304").unwrap();
        assert_eq!(
            (u.group, u.port, u.recv_buf_size),
            (Ipv4Addr::new(239, 255, 76, 67), 7851, Some(4194304))
        );
        let d = UdpmUrl::parse("udpm://").unwrap();
        assert_eq!((d.group, d.port, d.recv_buf_size), (Ipv4Addr::new(239, 255, 76, 67), 7667, None));
        assert_eq!(UdpmUrl::parse(LCM_DEFAULT_URL).unwrap().port, 7667);
        let e = UdpmUrl::parse("memq://").unwrap_err().to_string();
        assert!(e.contains("\"memq\" provider"), "{e}");
        assert!(UdpmUrl::parse("udpm://10.0.0.1:7667")
            .unwrap_err()
            .to_string()
            .contains("not an IPv4 multicast"));
        assert!(UdpmUrl::parse("udpm://239.255.76.67:x").unwrap_err().to_string().contains("port \"x\""));
    }
}
