//! Sockets: the framed TCP request/response channel (robot or gripper) and waiting on the UDP
//! state socket. Both sockets are non-blocking; waits go through `poll(2)` with a timeout, so
//! no call blocks longer than its deadline and nothing allocates after the connection is made.
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, Instant};

use crate::error::FrankaError;
use crate::wire::{Framing, WireError};

/// Longest TCP message buffered. Responses to what this client sends are a few bytes; only
/// GetRobotModel (a URDF, which this client never asks for) is longer.
const MAX_MESSAGE: usize = 64 * 1024;
/// Responses kept until asked for (a Move has two, StopMove adds one more; a gripper Stop can
/// leave the interrupted command's response unanswered for good).
const STORE: usize = 16;
/// Payload bytes kept per response: every status + version this client reads fits.
const KEPT: usize = 16;
/// Largest request this client sends (SetCollisionBehavior) plus a header.
const MAX_REQUEST: usize = 512;

/// Waits until `fd` is readable (or writable) or `timeout` passes; `Ok(false)` on timeout.
pub(crate) fn wait_fd(fd: RawFd, timeout: Duration, write: bool) -> io::Result<bool> {
    let events = if write { libc::POLLOUT } else { libc::POLLIN };
    let mut p = libc::pollfd { fd, events, revents: 0 };
    // Round up to whole milliseconds, so a short wait is not a busy poll.
    let ms = i32::try_from(timeout.as_micros().div_ceil(1000)).unwrap_or(i32::MAX);
    // SAFETY: `p` is a valid, exclusively borrowed pollfd for the duration of the call, and
    // nfds = 1 matches it.
    let r = unsafe { libc::poll(&mut p, 1, ms) };
    if r < 0 {
        let e = io::Error::last_os_error();
        return if e.kind() == io::ErrorKind::Interrupted { Ok(false) } else { Err(e) };
    }
    Ok(r > 0)
}

/// Waits until the state socket `udp` or the command socket `tcp` is readable or `timeout`
/// passes: `(udp readable, tcp readable)`. Watching TCP too makes a server that hangs up (its
/// process stopped) an error at once instead of after the state timeout.
pub(crate) fn wait_state_or_tcp(udp: RawFd, tcp: RawFd, timeout: Duration) -> io::Result<(bool, bool)> {
    let mut p = [libc::pollfd { fd: udp, events: libc::POLLIN, revents: 0 }, libc::pollfd { fd: tcp, events: libc::POLLIN, revents: 0 }];
    let ms = i32::try_from(timeout.as_micros().div_ceil(1000)).unwrap_or(i32::MAX);
    // SAFETY: `p` is a valid, exclusively borrowed array of 2 pollfds for the duration of the
    // call, and nfds = 2 matches it.
    let r = unsafe { libc::poll(p.as_mut_ptr(), 2, ms) };
    if r < 0 {
        let e = io::Error::last_os_error();
        return if e.kind() == io::ErrorKind::Interrupted { Ok((false, false)) } else { Err(e) };
    }
    let ready = |q: &libc::pollfd| q.revents & (libc::POLLIN | libc::POLLHUP | libc::POLLERR) != 0;
    Ok((ready(&p[0]), ready(&p[1])))
}

/// One response: the header's command and id, and the first bytes of its payload.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Response {
    command: u32,
    id: u32,
    len: usize,
    payload: [u8; KEPT],
}

impl Response {
    /// The kept payload (its first [`KEPT`] bytes).
    pub(crate) fn payload(&self) -> &[u8] {
        &self.payload[..self.len.min(KEPT)]
    }
    /// The full payload length as sent.
    pub(crate) fn full_len(&self) -> usize {
        self.len
    }
}

/// A framed TCP connection to the robot or the gripper.
#[derive(Debug)]
pub(crate) struct Tcp {
    stream: TcpStream,
    framing: Framing,
    server: &'static str,
    buf: Vec<u8>,
    filled: usize,
    next_id: u32,
    store: [Option<Response>; STORE],
    closed: bool,
}

impl Tcp {
    pub(crate) fn connect(host: &str, port: u16, framing: Framing, server: &'static str, timeout: Duration) -> Result<Self, FrankaError> {
        let err = |source| FrankaError::Connect { host: host.to_owned(), port, source };
        let addrs: Vec<SocketAddr> = (host, port).to_socket_addrs().map_err(err)?.collect();
        let mut last = io::Error::new(io::ErrorKind::NotFound, "the host name resolved to no address");
        for a in addrs {
            match TcpStream::connect_timeout(&a, timeout) {
                Ok(stream) => {
                    stream.set_nodelay(true).map_err(FrankaError::io("TCP_NODELAY"))?;
                    stream.set_nonblocking(true).map_err(FrankaError::io("non-blocking TCP"))?;
                    return Ok(Self { stream, framing, server, buf: vec![0; MAX_MESSAGE], filled: 0, next_id: 0, store: [None; STORE], closed: false });
                }
                Err(e) => last = e,
            }
        }
        Err(err(last))
    }

    pub(crate) fn fd(&self) -> RawFd {
        self.stream.as_raw_fd()
    }

    pub(crate) fn peer(&self) -> Result<SocketAddr, FrankaError> {
        self.stream.peer_addr().map_err(FrankaError::io("TCP peer address"))
    }

    /// Sends a request; returns its command id.
    pub(crate) fn request(&mut self, command: u32, payload: &[u8], timeout: Duration) -> Result<u32, FrankaError> {
        if self.closed {
            return Err(FrankaError::ConnectionClosed { server: self.server });
        }
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        let mut msg = [0u8; MAX_REQUEST];
        let n = self.framing.encode_header(&mut msg, command, id, payload.len());
        msg[n..n + payload.len()].copy_from_slice(payload);
        let mut rest = &msg[..n + payload.len()];
        let deadline = Instant::now() + timeout;
        while !rest.is_empty() {
            match self.stream.write(rest) {
                Ok(0) => return Err(self.close()),
                Ok(k) => rest = &rest[k..],
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    let left = deadline.saturating_duration_since(Instant::now());
                    if left.is_zero() || !wait_fd(self.stream.as_raw_fd(), left, true).map_err(FrankaError::io("poll TCP"))? {
                        return Err(FrankaError::ResponseTimeout { command: "sending a request", waited: timeout });
                    }
                }
                Err(e) if matches!(e.kind(), io::ErrorKind::BrokenPipe | io::ErrorKind::ConnectionReset) => return Err(self.close()),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(FrankaError::Io { what: "TCP send", source: e }),
            }
        }
        Ok(id)
    }

    fn close(&mut self) -> FrankaError {
        self.closed = true;
        FrankaError::ConnectionClosed { server: self.server }
    }

    /// Reads whatever has arrived (never blocks) and files complete responses.
    pub(crate) fn poll(&mut self) -> Result<(), FrankaError> {
        if self.closed {
            return Err(FrankaError::ConnectionClosed { server: self.server });
        }
        loop {
            match self.stream.read(&mut self.buf[self.filled..]) {
                Ok(0) => return Err(self.close()),
                Ok(k) => {
                    self.filled += k;
                    self.parse()?;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if e.kind() == io::ErrorKind::ConnectionReset => return Err(self.close()),
                Err(e) => return Err(FrankaError::Io { what: "TCP receive", source: e }),
            }
        }
    }

    fn parse(&mut self) -> Result<(), FrankaError> {
        let h = self.framing.header_size();
        let mut start = 0;
        while self.filled - start >= h {
            let hd = self.framing.decode_header(&self.buf[start..]);
            let size = hd.size as usize;
            if size < h || size > MAX_MESSAGE {
                return Err(WireError::BadMessageSize { size: hd.size, header: h, max: MAX_MESSAGE }.into());
            }
            if self.filled - start < size {
                break;
            }
            let body = &self.buf[start + h..start + size];
            let mut payload = [0u8; KEPT];
            let k = body.len().min(KEPT);
            payload[..k].copy_from_slice(&body[..k]);
            let r = Response { command: hd.command, id: hd.command_id, len: body.len(), payload };
            match self.store.iter_mut().find(|s| s.is_none()) {
                Some(slot) => *slot = Some(r),
                None => {
                    // Full: drop the oldest (a response nobody waited for).
                    self.store.rotate_left(1);
                    self.store[STORE - 1] = Some(r);
                }
            }
            start += size;
        }
        self.buf.copy_within(start..self.filled, 0);
        self.filled -= start;
        Ok(())
    }

    /// Takes the response to `(command, id)` if it has arrived (after [`Tcp::poll`]).
    pub(crate) fn take(&mut self, command: u32, id: u32) -> Option<Response> {
        let i = self.store.iter().position(|s| matches!(s, Some(r) if r.command == command && r.id == id))?;
        let r = self.store[i].take();
        // Keep arrival order.
        self.store[i..].rotate_left(1);
        r
    }

    /// Waits for the response to `(command, id)`.
    pub(crate) fn wait(&mut self, command: u32, id: u32, name: &'static str, timeout: Duration) -> Result<Response, FrankaError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(r) = self.take(command, id) {
                return Ok(r);
            }
            // A response that came just before the server hung up is still an answer.
            let polled = self.poll();
            if let Some(r) = self.take(command, id) {
                return Ok(r);
            }
            polled?;
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(FrankaError::ResponseTimeout { command: name, waited: timeout });
            }
            wait_fd(self.stream.as_raw_fd(), left, false).map_err(FrankaError::io("poll TCP"))?;
        }
    }
}

/// A non-blocking UDP socket bound to an ephemeral port on all interfaces of the peer's
/// address family.
pub(crate) fn bind_udp(peer: SocketAddr) -> Result<(UdpSocket, u16), FrankaError> {
    let any: SocketAddr = if peer.is_ipv6() { (std::net::Ipv6Addr::UNSPECIFIED, 0).into() } else { (std::net::Ipv4Addr::UNSPECIFIED, 0).into() };
    let s = UdpSocket::bind(any).map_err(FrankaError::io("binding the UDP state socket"))?;
    s.set_nonblocking(true).map_err(FrankaError::io("non-blocking UDP"))?;
    let port = s.local_addr().map_err(FrankaError::io("UDP local address"))?.port();
    Ok((s, port))
}
