//! The live stream's accept thread: it accepts every connection at once and runs all their
//! WebSocket handshakes side by side ([`super::handshake`]), checks the subprotocol and
//! `max_clients` in the handshake's callback, hands each completed one to a client thread,
//! and counts and logs (rate-limited) the ones that fail. It never blocks on a client.

use std::io;
use std::net::{SocketAddr, TcpListener};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use tungstenite::handshake::server::{Callback, ErrorResponse, Request, Response};

use super::client::{bound_send_buffer, client_connected, error_response, ws_config};
use super::handshake::{HANDSHAKE_DEADLINE, Handshakes, MAX_PENDING_HANDSHAKES, Outcome};
use super::{SUBPROTOCOL, SUBPROTOCOL_SDK, SUBPROTOCOLS, Shared};

/// How long the accept thread sleeps at most with no handshake in flight: how soon it sees
/// the stop flag.
const ACCEPT_IDLE: Duration = Duration::from_millis(20);
/// Handshake failures logged one by one per [`FAILURE_LOG_WINDOW`]; beyond, they are
/// counted and summed up in one line (a flood of connections does not flood the log).
const FAILURE_LOG_LINES: u32 = 10;
const FAILURE_LOG_WINDOW: Duration = Duration::from_secs(10);

/// The accept thread, until the stream stops.
pub(super) fn accept_loop(shared: &Arc<Shared>, listener: &TcpListener) {
    let mut n = 0u64;
    let mut handshakes = Handshakes::new(HANDSHAKE_DEADLINE, MAX_PENDING_HANDSHAKES);
    let mut failures = FailureLog::new(Instant::now());
    while !shared.stop.load(Ordering::Acquire) {
        handshakes.wait(listener, ACCEPT_IDLE, Instant::now());
        let now = Instant::now();
        // The connections waiting in the kernel's queue (at most a cap's worth, so that a
        // flood cannot keep this loop from the handshakes), then every handshake a step.
        for _ in 0..MAX_PENDING_HANDSHAKES {
            match listener.accept() {
                Ok((stream, addr)) => {
                    let _ = stream.set_nodelay(true);
                    bound_send_buffer(&stream);
                    let negotiate = Negotiate(Arc::clone(shared));
                    match handshakes.start(stream, addr, negotiate, ws_config(), now) {
                        Ok(Some(oldest)) => {
                            handshake_failed(shared, &mut failures, now, oldest, &Outcome::Evicted);
                        }
                        Ok(None) => {}
                        Err(e) => tracing::warn!("live telemetry: {addr}: {e}"),
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) => {
                    // Out of descriptors, say: the listener stays readable, so pause.
                    tracing::warn!("live telemetry: accept: {e}");
                    std::thread::sleep(Duration::from_millis(100));
                    break;
                }
            }
        }
        handshakes.advance(now, |addr, outcome| match outcome {
            Outcome::Connected(ws) => {
                n += 1;
                client_connected(shared, *ws, addr, n);
            }
            other => handshake_failed(shared, &mut failures, now, addr, &other),
        });
        shared
            .n
            .pending
            .store(handshakes.len() as u64, Ordering::Relaxed);
    }
    failures.flush();
}

/// The handshake's callback: the subprotocol and `max_clients`. It runs on the accept
/// thread, which also registers each client as soon as its handshake ends, so the count
/// it checks is never stale.
#[derive(Debug)]
struct Negotiate(Arc<Shared>);

impl Callback for Negotiate {
    fn on_request(self, req: &Request, mut resp: Response) -> Result<Response, ErrorResponse> {
        let offered = req
            .headers()
            .get_all("Sec-WebSocket-Protocol")
            .iter()
            .filter_map(|v| v.to_str().ok())
            .flat_map(|v| v.split(','))
            .map(str::trim)
            .collect::<Vec<_>>();
        let Some(chosen) = SUBPROTOCOLS.iter().find(|p| offered.contains(p)) else {
            return Err(error_response(
                400,
                format!(
                    "dualvd's live stream speaks the WebSocket subprotocol {SUBPROTOCOL} (or {SUBPROTOCOL_SDK}) only: ask for it (Sec-WebSocket-Protocol)\n"
                ),
            ));
        };
        let max = self.0.cfg.max_clients as usize;
        if self.0.clients().len() >= max {
            return Err(error_response(
                503,
                format!(
                    "dualvd's live stream already has its {max} clients (telemetry.live.max_clients): try again later\n"
                ),
            ));
        }
        resp.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            tungstenite::http::HeaderValue::from_static(chosen),
        );
        Ok(resp)
    }
}

/// Rate-limited log of failed handshakes: [`FAILURE_LOG_LINES`] lines per window, then
/// one line with the count of the rest.
#[derive(Debug)]
struct FailureLog {
    window_start: Instant,
    lines: u32,
    unlogged: u64,
}

impl FailureLog {
    fn new(now: Instant) -> Self {
        Self {
            window_start: now,
            lines: 0,
            unlogged: 0,
        }
    }

    /// Whether to log this failure one by one.
    fn admit(&mut self, now: Instant) -> bool {
        if now.duration_since(self.window_start) >= FAILURE_LOG_WINDOW {
            self.flush();
            self.window_start = now;
            self.lines = 0;
        }
        if self.lines < FAILURE_LOG_LINES {
            self.lines += 1;
            true
        } else {
            self.unlogged += 1;
            false
        }
    }

    fn flush(&mut self) {
        if self.unlogged > 0 {
            tracing::warn!(
                "live telemetry: {} more failed handshakes not logged one by one (counted in the statistics)",
                self.unlogged
            );
            self.unlogged = 0;
        }
    }
}

fn handshake_failed(
    shared: &Shared,
    log: &mut FailureLog,
    now: Instant,
    addr: SocketAddr,
    outcome: &Outcome,
) {
    let max = shared.cfg.max_clients;
    let n = &shared.n;
    let why = match outcome {
        Outcome::Connected(_) => return,
        Outcome::Refused(503) => {
            n.refused.fetch_add(1, Ordering::Relaxed);
            format!("refused: {max} clients already connected (telemetry.live.max_clients)")
        }
        Outcome::Refused(status) => {
            n.rejected.fetch_add(1, Ordering::Relaxed);
            format!("handshake refused with HTTP {status}")
        }
        Outcome::Failed(e) => {
            n.rejected.fetch_add(1, Ordering::Relaxed);
            format!("handshake failed: {e}")
        }
        Outcome::TimedOut => {
            n.rejected.fetch_add(1, Ordering::Relaxed);
            n.timed_out.fetch_add(1, Ordering::Relaxed);
            format!(
                "handshake not finished within {} s: dropped",
                HANDSHAKE_DEADLINE.as_secs_f64()
            )
        }
        Outcome::Evicted => {
            n.rejected.fetch_add(1, Ordering::Relaxed);
            n.evicted.fetch_add(1, Ordering::Relaxed);
            format!(
                "handshake dropped unfinished: {MAX_PENDING_HANDSHAKES} handshakes in flight, a newer connection took its place"
            )
        }
    };
    if log.admit(now) {
        tracing::warn!("live telemetry: {addr}: {why}");
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{cfg, ctx, read_json, wait_for};
    use super::super::*;
    use std::io;
    use std::net::TcpStream;
    use tungstenite::Message;
    use tungstenite::client::IntoClientRequest;
    use tungstenite::protocol::WebSocket;

    /// Taken by the two tests that open many stalled connections and need their viewer
    /// served well inside the 2 s handshake deadline: they do not load the host together.
    static SOCKET_STORM: Mutex<()> = Mutex::new(());

    fn storm_lock() -> MutexGuard<'static, ()> {
        SOCKET_STORM.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// A viewer's handshake with a hang guard: (the socket, its serverInfo).
    fn viewer(addr: SocketAddr) -> Result<(WebSocket<TcpStream>, Value), String> {
        let tcp = TcpStream::connect(addr).map_err(|e| e.to_string())?;
        tcp.set_read_timeout(Some(Duration::from_secs(10)))
            .map_err(|e| e.to_string())?;
        let mut req = format!("ws://{addr}")
            .into_client_request()
            .map_err(|e| e.to_string())?;
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            tungstenite::http::HeaderValue::from_static(SUBPROTOCOL),
        );
        let (mut ws, _) = tungstenite::client(req, tcp).map_err(|e| format!("handshake: {e}"))?;
        match ws.read().map_err(|e| format!("serverInfo: {e}"))? {
            Message::Text(t) => Ok((ws, serde_json::from_str(t.as_str()).expect("json"))),
            other => Err(format!("expected text, got {other:?}")),
        }
    }

    /// Whether the server has not closed `s` (nothing to read, no end of stream).
    fn still_open(s: &TcpStream) -> bool {
        s.set_nonblocking(true).expect("nonblocking");
        let mut b = [0u8; 1];
        let open = matches!(s.peek(&mut b), Err(e) if e.kind() == io::ErrorKind::WouldBlock);
        s.set_nonblocking(false).expect("blocking");
        open
    }

    /// Blocks (10 s hang guard) until the server closes `s`.
    fn closed_by_server(s: &mut TcpStream) -> bool {
        use std::io::Read;
        s.set_read_timeout(Some(Duration::from_secs(10)))
            .expect("timeout");
        let mut b = [0u8; 256];
        loop {
            match s.read(&mut b) {
                Ok(0) => return true,
                Ok(_) => {}
                Err(e) if e.kind() == io::ErrorKind::ConnectionReset => return true,
                Err(_) => return false,
            }
        }
    }

    /// Issue 18, item 7: three TCP connections that send nothing and one that sends a
    /// header line every 0.5 s (inside any per-read timeout) neither delay a viewer nor
    /// outlive the handshake deadline.
    #[test]
    fn stalled_handshakes_do_not_delay_a_viewer_and_end_at_the_deadline() {
        use std::io::Write;
        let _storm = storm_lock();
        use std::sync::atomic::AtomicU32;
        const LINES: u32 = 40;
        let server = LiveServer::start(&cfg(2, 16), ctx()).expect("start");
        let addr = server.local_addr();
        let stats = server.stats();
        let mut silent: Vec<TcpStream> = (0..3)
            .map(|_| TcpStream::connect(addr).expect("silent"))
            .collect();
        let sent = Arc::new(AtomicU32::new(0));
        let sent_t = Arc::clone(&sent);
        let trickler = std::thread::spawn(move || {
            let mut s = TcpStream::connect(addr).expect("trickler");
            let _ = s.write_all(b"GET / HTTP/1.1\r\n");
            for k in 0..LINES {
                std::thread::sleep(Duration::from_millis(500));
                if s.write_all(format!("X-Slow-{k}: {k}\r\n").as_bytes())
                    .is_err()
                {
                    break;
                }
                sent_t.fetch_add(1, Ordering::Relaxed);
            }
            s
        });
        // The stalled ones connect first.
        std::thread::sleep(Duration::from_millis(100));
        let (mut ws, info) = viewer(addr).expect("the viewer gets in");
        assert_eq!(info["op"], "serverInfo");
        let open = silent.iter().filter(|s| still_open(s)).count();
        assert_eq!(
            (open, trickler.is_finished()),
            (3, false),
            "the viewer was served while the stalled handshakes were still in flight"
        );
        assert_eq!(read_json(&mut ws)["op"], "advertise");
        for s in &mut silent {
            assert!(closed_by_server(s), "a silent connection is dropped");
        }
        let mut trickling = trickler.join().expect("trickler");
        assert!(
            sent.load(Ordering::Relaxed) < LINES,
            "the trickler was dropped while it still sent header lines"
        );
        assert!(closed_by_server(&mut trickling));
        wait_for(|| stats.snapshot().handshakes_pending == 0);
        let s = stats.snapshot();
        assert_eq!(
            (s.handshakes_timed_out, s.rejected, s.clients_served),
            (4, 4, 1)
        );
        assert_eq!((s.refused, s.handshakes_evicted), (0, 0));
        drop(ws);
    }

    /// A handshake in flight does not hold up the end of the stream: before, the accept
    /// thread sat in a trickling client's handshake and `finish` reported it "did not
    /// stop in time" (a `run` then exits 4).
    #[test]
    fn a_trickling_handshake_does_not_hold_up_the_shutdown() {
        use std::io::Write;
        let server = LiveServer::start(&cfg(2, 16), ctx()).expect("start");
        let addr = server.local_addr();
        let stats = server.stats();
        let stop = Arc::new(AtomicBool::new(false));
        let stop_t = Arc::clone(&stop);
        let trickler = std::thread::spawn(move || {
            let mut s = TcpStream::connect(addr).expect("trickler");
            let _ = s.write_all(b"GET / HTTP/1.1\r\n");
            let mut k = 0u32;
            while !stop_t.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(100));
                if s.write_all(format!("X-Slow-{k}: {k}\r\n").as_bytes())
                    .is_err()
                {
                    break;
                }
                k += 1;
            }
        });
        wait_for(|| stats.snapshot().handshakes_pending == 1);
        let mut feed = server.feed();
        let problems = feed.finish(LogEnd::Complete);
        stop.store(true, Ordering::Relaxed);
        trickler.join().expect("trickler");
        assert!(problems.is_empty(), "{problems:?}");
    }

    /// At the cap of pending handshakes a new connection drops the oldest pending one:
    /// a flood of silent connections does not lock a viewer out.
    #[test]
    fn at_the_cap_the_oldest_pending_handshake_makes_room_for_a_viewer() {
        let _storm = storm_lock();
        let server = LiveServer::start(&cfg(2, 16), ctx()).expect("start");
        let addr = server.local_addr();
        let stats = server.stats();
        let mut silent: Vec<TcpStream> = (0..MAX_PENDING_HANDSHAKES)
            .map(|_| TcpStream::connect(addr).expect("silent"))
            .collect();
        wait_for(|| stats.snapshot().handshakes_pending == MAX_PENDING_HANDSHAKES as u64);
        let (_ws, info) = viewer(addr).expect("the viewer gets in");
        assert_eq!(info["op"], "serverInfo");
        assert!(closed_by_server(&mut silent[0]), "the oldest was dropped");
        let open = silent[1..].iter().filter(|s| still_open(s)).count();
        assert_eq!(open, MAX_PENDING_HANDSHAKES - 1, "only the oldest");
        let s = stats.snapshot();
        assert_eq!((s.handshakes_evicted, s.clients_served), (1, 1));
    }

    /// `max_clients` holds when handshakes end in the same pass: one slot, two complete
    /// requests sent together, one 101 and one 503.
    #[test]
    fn max_clients_holds_for_handshakes_that_end_together() {
        use std::io::{Read, Write};
        let server = LiveServer::start(&cfg(1, 16), ctx()).expect("start");
        let addr = server.local_addr();
        let stats = server.stats();
        let request = format!(
            "GET / HTTP/1.1\r\nHost: {addr}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
        );
        let mut pair: Vec<TcpStream> = (0..2)
            .map(|_| TcpStream::connect(addr).expect("connect"))
            .collect();
        for s in &mut pair {
            s.write_all(request.as_bytes()).expect("request");
        }
        let mut statuses: Vec<String> = pair
            .iter_mut()
            .map(|s| {
                s.set_read_timeout(Some(Duration::from_secs(10)))
                    .expect("timeout");
                let mut b = [0u8; 12];
                s.read_exact(&mut b).expect("status line");
                String::from_utf8_lossy(&b[9..12]).into_owned()
            })
            .collect();
        statuses.sort();
        assert_eq!(statuses, ["101", "503"]);
        wait_for(|| stats.snapshot().refused == 1);
        assert_eq!(stats.snapshot().clients_served, 1);
    }
}
