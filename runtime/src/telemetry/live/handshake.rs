//! The live stream's WebSocket handshakes, all in flight at once on the accept thread.
//!
//! Each accepted connection is a tungstenite [`MidHandshake`] on a non-blocking socket. The
//! accept thread waits in poll(2) on the listener and every pending socket, then advances
//! each handshake as far as its socket allows; none waits for another. So a client that
//! sends nothing, or one header line a second, costs one pending slot and nobody's time:
//!
//! - **deadline**: a handshake not finished [`HANDSHAKE_DEADLINE`] after its accept is
//!   dropped (connection closed, no reply: it may be half-way through a request or a
//!   response), whatever it sent meanwhile. A total deadline, not one per read, so a
//!   trickle of bytes does not extend it;
//! - **cap**: at most [`MAX_PENDING_HANDSHAKES`] at once. At the cap, a new connection
//!   drops the **oldest** pending one: a real viewer finishes its handshake in
//!   milliseconds, so somebody flooding the port has to open `MAX_PENDING_HANDSHAKES`
//!   connections within that time to push it out, whereas refusing new connections at the
//!   cap would lock every viewer out for as long as the flood kept the slots full;
//! - **size**: tungstenite refuses a request over 64 KiB or 512 reads (`AttackAttempt`).
//!
//! A handshake's end is handed to the caller's closure at once, before the next one is
//! advanced, so that a `max_clients` check in the handshake's callback sees every client
//! that got in before it (one thread decides, in order: no two can take the last slot).

use std::collections::VecDeque;
use std::fmt;
use std::io;
use std::net::{SocketAddr, TcpStream};
use std::os::fd::{AsRawFd, RawFd};
use std::time::{Duration, Instant};

use tungstenite::Error as WsError;
use tungstenite::handshake::server::{Callback, ServerHandshake};
use tungstenite::handshake::{HandshakeError, MidHandshake};
use tungstenite::protocol::{WebSocket, WebSocketConfig};

/// Time from accept to a completed handshake, at most; then the connection is dropped.
pub const HANDSHAKE_DEADLINE: Duration = Duration::from_secs(2);
/// Handshakes in flight at once; a new one beyond drops the oldest.
pub const MAX_PENDING_HANDSHAKES: usize = 64;
/// The longest the accept thread sleeps with handshakes in flight: a handshake whose reply
/// could not be written at once (its socket full) is retried this often, and the deadlines
/// are checked at least this often.
const TICK_PENDING: Duration = Duration::from_millis(10);

type Mid<C> = MidHandshake<ServerHandshake<TcpStream, C>>;

/// How one handshake ended.
#[derive(Debug)]
pub enum Outcome {
    /// A WebSocket: hand it to a client thread (boxed: it is large, the others small).
    Connected(Box<WebSocket<TcpStream>>),
    /// Answered with this HTTP error status (the callback refused it) and closed.
    Refused(u16),
    /// The request was not a WebSocket upgrade, the peer went away, or it was too large.
    Failed(WsError),
    /// Not finished by the deadline: dropped.
    TimedOut,
    /// Dropped unfinished to make room for a newer connection at the cap.
    Evicted,
}

struct Pending<C: Callback> {
    addr: SocketAddr,
    deadline: Instant,
    fd: RawFd,
    /// `None` only while it is being advanced.
    mid: Option<Mid<C>>,
}

/// The handshakes in flight.
pub struct Handshakes<C: Callback> {
    pending: VecDeque<Pending<C>>,
    deadline: Duration,
    cap: usize,
    fds: Vec<libc::pollfd>,
}

impl<C: Callback> fmt::Debug for Handshakes<C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Handshakes")
            .field("pending", &self.pending.len())
            .field("deadline", &self.deadline)
            .field("cap", &self.cap)
            .finish()
    }
}

impl<C: Callback> Handshakes<C> {
    /// `cap` is at least 1.
    pub fn new(deadline: Duration, cap: usize) -> Self {
        let cap = cap.max(1);
        Self {
            pending: VecDeque::with_capacity(cap),
            deadline,
            cap,
            fds: Vec::with_capacity(cap + 1),
        }
    }

    /// Handshakes in flight.
    pub fn len(&self) -> usize {
        self.pending.len()
    }

    /// Starts the handshake of a connection accepted at `accepted`, which is made
    /// non-blocking here. At the cap the oldest pending handshake is dropped first: its
    /// address is returned.
    pub fn start(
        &mut self,
        stream: TcpStream,
        addr: SocketAddr,
        callback: C,
        config: WebSocketConfig,
        accepted: Instant,
    ) -> io::Result<Option<SocketAddr>> {
        stream.set_nonblocking(true)?;
        let evicted = if self.pending.len() >= self.cap {
            self.pending.pop_front().map(|p| p.addr)
        } else {
            None
        };
        let fd = stream.as_raw_fd();
        self.pending.push_back(Pending {
            addr,
            deadline: accepted + self.deadline,
            fd,
            mid: Some(ServerHandshake::start(stream, callback, Some(config))),
        });
        Ok(evicted)
    }

    /// Advances every pending handshake as far as its socket allows (none blocks), and
    /// drops those still unfinished past their deadline at `now`. Each one that ends goes
    /// to `ended` at once, in the order they were accepted.
    pub fn advance(&mut self, now: Instant, mut ended: impl FnMut(SocketAddr, Outcome)) {
        let mut i = 0;
        while i < self.pending.len() {
            let p = &mut self.pending[i];
            let Some(mid) = p.mid.take() else {
                // Not reachable (only this loop takes it, and puts it back or removes it).
                self.pending.remove(i);
                continue;
            };
            let outcome = match mid.handshake() {
                Ok(ws) => Outcome::Connected(Box::new(ws)),
                Err(HandshakeError::Interrupted(mid)) if now < p.deadline => {
                    p.mid = Some(mid);
                    i += 1;
                    continue;
                }
                Err(HandshakeError::Interrupted(_)) => Outcome::TimedOut,
                Err(HandshakeError::Failure(WsError::Http(resp))) => {
                    Outcome::Refused(resp.status().as_u16())
                }
                Err(HandshakeError::Failure(e)) => Outcome::Failed(e),
            };
            let addr = p.addr;
            self.pending.remove(i);
            ended(addr, outcome);
        }
    }

    /// Waits until `listener` or a pending socket has something to read, or at most
    /// `idle` (with handshakes in flight, at most [`TICK_PENDING`] or until the next
    /// deadline).
    pub fn wait(&mut self, listener: &impl AsRawFd, idle: Duration, now: Instant) {
        let mut timeout = idle;
        if !self.pending.is_empty() {
            timeout = timeout.min(TICK_PENDING);
        }
        if let Some(next) = self.pending.iter().map(|p| p.deadline).min() {
            timeout = timeout.min(next.saturating_duration_since(now));
        }
        self.fds.clear();
        for fd in std::iter::once(listener.as_raw_fd()).chain(self.pending.iter().map(|p| p.fd)) {
            self.fds.push(libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            });
        }
        let timeout_ms = libc::c_int::try_from(timeout.as_millis()).unwrap_or(libc::c_int::MAX);
        // SAFETY: `fds` is a live, initialised array of `fds.len()` pollfd; the kernel
        // writes only their `revents`. Its result is not needed: whatever woke it (data,
        // a hang-up, the timeout, a signal), the caller advances everything.
        unsafe {
            libc::poll(
                self.fds.as_mut_ptr(),
                self.fds.len() as libc::nfds_t,
                timeout_ms,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::{Read, Write};
    use std::net::TcpListener;
    use tungstenite::handshake::server::{ErrorResponse, Request, Response};

    fn accept_cb(_: &Request, r: Response) -> Result<Response, ErrorResponse> {
        Ok(r)
    }

    type Cb = fn(&Request, Response) -> Result<Response, ErrorResponse>;

    fn pair(listener: &TcpListener) -> (TcpStream, TcpStream, SocketAddr) {
        let client = TcpStream::connect(listener.local_addr().expect("addr")).expect("connect");
        let (server, addr) = listener.accept().expect("accept");
        (client, server, addr)
    }

    const REQUEST: &str = "GET / HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n";

    fn peer_closed(s: &mut TcpStream) -> bool {
        s.set_read_timeout(Some(Duration::from_secs(10)))
            .expect("timeout");
        let mut buf = [0u8; 256];
        loop {
            match s.read(&mut buf) {
                Ok(0) => return true,
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::ConnectionReset => return true,
                Err(_) => return false,
            }
        }
    }

    /// A trickle of header lines, each well inside the deadline, does not extend it: the
    /// deadline counts from the accept.
    #[test]
    fn the_deadline_is_total_not_per_read() {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let mut hs: Handshakes<Cb> = Handshakes::new(Duration::from_secs(2), 4);
        let (mut slow, server, addr) = pair(&listener);
        let t0 = Instant::now();
        hs.start(server, addr, accept_cb, WebSocketConfig::default(), t0)
            .expect("start");
        let mut ended = Vec::new();
        // Simulated time: one header line every 0.5 s of `now`, up to 10 of them (5 s).
        slow.write_all(b"GET / HTTP/1.1\r\n").expect("write");
        for k in 1..=10u32 {
            slow.write_all(format!("X-Slow-{k}: {k}\r\n").as_bytes())
                .expect("write");
            std::thread::sleep(Duration::from_millis(5));
            let now = t0 + Duration::from_millis(500 * u64::from(k));
            hs.advance(now, |a, o| ended.push((k, a, o)));
            if !ended.is_empty() {
                break;
            }
        }
        assert_eq!(ended.len(), 1, "{ended:?}");
        let (k, a, o) = &ended[0];
        assert_eq!(*a, addr);
        assert!(matches!(o, Outcome::TimedOut), "{o:?}");
        // At the first look at or after 2 s from the accept (line 4 at 2.0 s).
        assert_eq!(*k, 4);
        assert_eq!(hs.len(), 0);
        assert!(peer_closed(&mut slow), "the connection is closed");
    }

    /// At the cap a new connection drops the oldest pending one; a complete request among
    /// stalled ones is answered in the same pass, whatever stands before it.
    #[test]
    fn at_the_cap_the_oldest_is_dropped_and_a_ready_one_does_not_wait() {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        let mut hs: Handshakes<Cb> = Handshakes::new(Duration::from_secs(2), 3);
        let t0 = Instant::now();
        let mut clients = Vec::new();
        let mut evicted = Vec::new();
        let mut addrs = Vec::new();
        for _ in 0..4 {
            let (c, s, a) = pair(&listener);
            addrs.push(a);
            clients.push(c);
            if let Some(e) = hs
                .start(s, a, accept_cb, WebSocketConfig::default(), t0)
                .expect("start")
            {
                evicted.push(e);
            }
        }
        assert_eq!(evicted, [addrs[0]], "the oldest goes");
        assert_eq!(hs.len(), 3);
        assert!(peer_closed(&mut clients[0]));
        // The newest sends its whole request; the two before it stay silent.
        clients[3].write_all(REQUEST.as_bytes()).expect("write");
        std::thread::sleep(Duration::from_millis(20));
        let mut ended = Vec::new();
        hs.advance(t0 + Duration::from_millis(30), |a, o| ended.push((a, o)));
        assert_eq!(ended.len(), 1, "{ended:?}");
        assert_eq!(ended[0].0, addrs[3]);
        assert!(
            matches!(ended[0].1, Outcome::Connected(_)),
            "{:?}",
            ended[0].1
        );
        assert_eq!(hs.len(), 2, "the silent ones still pending");
        let mut reply = [0u8; 12];
        clients[3].read_exact(&mut reply).expect("reply");
        assert_eq!(&reply, b"HTTP/1.1 101");
        // A peer that gives up is a failure, not a timeout.
        drop(clients.remove(1));
        std::thread::sleep(Duration::from_millis(20));
        ended.clear();
        hs.advance(t0 + Duration::from_millis(60), |a, o| ended.push((a, o)));
        assert_eq!(ended.len(), 1, "{ended:?}");
        assert_eq!(ended[0].0, addrs[1]);
        assert!(matches!(ended[0].1, Outcome::Failed(_)), "{:?}", ended[0].1);
    }

    /// The wait ends because the listener has a connection: when it returns, the
    /// connection is there to accept.
    #[test]
    fn waiting_ends_with_a_connection() {
        let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
        listener.set_nonblocking(true).expect("nonblocking");
        let mut hs: Handshakes<Cb> = Handshakes::new(Duration::from_secs(2), 3);
        let addr = listener.local_addr().expect("addr");
        let connector = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(50));
            TcpStream::connect(addr).expect("connect")
        });
        // Idle (nothing pending): only the connection (or the 60 s hang guard) ends it.
        hs.wait(&listener, Duration::from_secs(60), Instant::now());
        listener.accept().expect("a connection is waiting");
        let _client = connector.join().expect("connector");
    }
}
