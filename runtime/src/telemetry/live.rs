//! The live telemetry stream: a read-only subset of the Foxglove WebSocket protocol v1
//! (subprotocol `foxglove.websocket.v1`), so that Foxglove or Lichtblick ("Open
//! connection" → "Foxglove WebSocket" → `ws://127.0.0.1:8765`) plots a run as it happens.
//!
//! Built on `tungstenite` with plain threads (no async runtime: docs/telemetry.md says
//! why not the foxglove SDK). The threads, none of them real-time:
//!
//! - the **writer thread** (rt logger, serve recorder, offline loop) calls
//!   [`LiveFeed::record`]: decimation to `rate_hz` by record time, then a `try_send` of the
//!   `Copy` record into a bounded channel. It never blocks, never encodes, never touches a
//!   socket; a full channel drops the record (counted: `feed_dropped`);
//! - the **broadcaster** encodes each record once per subscribed channel (JSON,
//!   [`channels::encode`]) and pushes the payload (shared, `Arc`) into the queue of every
//!   client subscribed to it. A queue holds at most `client_backlog` messages; when full the
//!   oldest is dropped and counted for that client only;
//! - the **accept thread** does the WebSocket handshakes, all at once on non-blocking
//!   sockets ([`handshake`]): each has a total deadline from its accept and none waits for
//!   another, so silent or trickling connections delay nobody; the client must ask for
//!   `foxglove.websocket.v1` (else HTTP 400); beyond `max_clients` it gets HTTP 503 with
//!   the reason;
//! - one **thread per client** on a non-blocking socket: reads `subscribe`/`unsubscribe`
//!   (anything else gets a `status` warning, "dualvd's live stream is read-only", and is
//!   ignored: nothing a client sends reaches the control loop), and writes its queue into
//!   the socket only while the socket takes it, so a client that stops reading fills its
//!   own queue (drops counted) and nobody else's.
//!
//! [`LiveFeed::finish`] stops the threads and closes the clients with a close frame.

use std::collections::VecDeque;
use std::net::{SocketAddr, TcpListener};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use dualv_config::LiveSection;
use serde::Serialize;
use serde_json::{Value, json};

mod accept;
mod client;
mod handshake;

use accept::accept_loop;
use handshake::{HANDSHAKE_DEADLINE, MAX_PENDING_HANDSHAKES};

use super::RecordTap;
use super::channels::{self, Channel, RunContext};
use crate::control::TelemetryRecord;
use crate::rt::logger::LogEnd;
use crate::rt::thread::{SMALL_STACK, spawn_helper};

/// The WebSocket subprotocol a client must ask for.
pub const SUBPROTOCOL: &str = "foxglove.websocket.v1";
/// The name the current Foxglove SDK and app negotiate for the same protocol (channels
/// advertised with their schemas inline); accepted as well, so that both the Foxglove app
/// and Lichtblick connect. (`foxglove.sdk.v1.1`, with a per-connection schema table, is
/// not spoken.)
pub const SUBPROTOCOL_SDK: &str = "foxglove.sdk.v1";
/// Accepted subprotocols, in order of preference.
pub const SUBPROTOCOLS: [&str; 2] = [SUBPROTOCOL, SUBPROTOCOL_SDK];
/// The warning every unsupported client request gets.
pub const READ_ONLY: &str = "dualvd's live stream is read-only";
/// Opcode of a binary Message Data frame.
pub const OP_MESSAGE_DATA: u8 = 0x01;
/// Records between the writer thread and the broadcaster.
const FEED_CAPACITY: usize = 1024;
/// Messages a client thread hands the socket at a time (only when the previous batch left).
const WRITE_BATCH: usize = 64;
/// How long finishing waits for queued messages and the close handshake, per client.
const CLOSE_GRACE: Duration = Duration::from_millis(500);
/// How long [`LiveFeed::finish`] waits for all threads.
const JOIN_TIMEOUT: Duration = Duration::from_secs(3);
/// Ended clients kept in the statistics (a long `serve` sees many).
const KEPT_CLIENT_REPORTS: usize = 64;

/// The binary Message Data frame: opcode 0x01, subscription id (u32 LE), log time (u64 LE,
/// ns), payload. Into `out` (cleared first).
pub fn message_data_frame(subscription: u32, log_time_ns: u64, payload: &[u8], out: &mut Vec<u8>) {
    out.clear();
    out.reserve(13 + payload.len());
    out.push(OP_MESSAGE_DATA);
    out.extend_from_slice(&subscription.to_le_bytes());
    out.extend_from_slice(&log_time_ns.to_le_bytes());
    out.extend_from_slice(payload);
}

/// Channel id of the protocol for a channel: its index + 1.
pub fn channel_id(ch: Channel) -> u32 {
    ch as u32 + 1
}

/// The `advertise` message of the five channels.
pub fn advertise_json() -> Value {
    let channels: Vec<Value> = Channel::ALL
        .iter()
        .map(|&ch| {
            let d = ch.def();
            json!({
                "id": channel_id(ch),
                "topic": d.topic,
                "encoding": channels::MESSAGE_ENCODING,
                "schemaName": d.schema_name,
                "schema": d.schema,
                "schemaEncoding": channels::SCHEMA_ENCODING,
            })
        })
        .collect();
    json!({"op": "advertise", "channels": channels})
}

fn status_json(level: u8, message: &str) -> Value {
    json!({"op": "status", "level": level, "message": message})
}

/// Keeps the records to stream: the first, every change of `state` or `fault`, and
/// otherwise one every `1/rate_hz` of record time `t_s` (a record time that goes back, as
/// a new run in `serve` may, restarts the schedule).
#[derive(Debug, Clone)]
pub struct Decimator {
    period_s: f64,
    next_t: f64,
    last_t: f64,
    last: Option<(u8, u8)>,
}

impl Decimator {
    pub fn new(rate_hz: f64) -> Self {
        Self {
            period_s: if rate_hz > 0.0 { 1.0 / rate_hz } else { 0.0 },
            next_t: f64::NEG_INFINITY,
            last_t: f64::NEG_INFINITY,
            last: None,
        }
    }

    /// Whether `r` is streamed.
    pub fn take(&mut self, r: &TelemetryRecord) -> bool {
        let changed = self.last != Some((r.state, r.fault));
        self.last = Some((r.state, r.fault));
        let t = r.t_s;
        if !t.is_finite() {
            return changed;
        }
        if t < self.last_t {
            self.next_t = f64::NEG_INFINITY;
        }
        self.last_t = t;
        // Record times are sums of periods: allow for their rounding.
        let due = t + self.period_s * 1e-6 >= self.next_t;
        if due {
            self.next_t = if self.next_t.is_finite() {
                self.next_t + self.period_s
            } else {
                t + self.period_s
            };
            if self.next_t <= t {
                // A gap in the records: restart the schedule from here.
                self.next_t = t + self.period_s;
            }
        }
        due || changed
    }
}

/// One client, as the statistics show it.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ClientStats {
    pub address: String,
    /// Seconds after the stream started.
    pub connected_at_s: f64,
    /// `None` while connected.
    pub disconnected_at_s: Option<f64>,
    pub connected: bool,
    /// How it ended (`closed by the client`, `lost: …`, `closed by dualvd`).
    pub end: Option<String>,
    /// Messages handed to its socket.
    pub sent: u64,
    /// Messages dropped from its full queue (it did not read fast enough).
    pub dropped: u64,
}

/// The stream's statistics (`rt-stats.json` field `live`, the serve status).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct LiveStats {
    pub address: String,
    pub rate_hz: f64,
    pub max_clients: u32,
    pub client_backlog: u32,
    /// Clients that completed the handshake.
    pub clients_served: u64,
    pub clients_connected: u64,
    pub max_concurrent: u64,
    /// Refused at the handshake because `max_clients` were connected (HTTP 503).
    pub refused: u64,
    /// Handshakes that failed otherwise (no `foxglove.websocket.v1`, not WebSocket, the
    /// peer gone, past the deadline, dropped at the cap).
    pub rejected: u64,
    /// Of `rejected`: not finished within the handshake deadline (2 s from accept).
    pub handshakes_timed_out: u64,
    /// Of `rejected`: dropped unfinished at the cap of pending handshakes (64), the oldest
    /// first, to make room for a newer connection.
    pub handshakes_evicted: u64,
    /// Handshakes in flight now.
    pub handshakes_pending: u64,
    /// Records the decimation kept and the broadcaster received.
    pub records_streamed: u64,
    /// Records the broadcaster could not take (its channel full): lost for every client.
    pub feed_dropped: u64,
    /// Message Data frames handed to client sockets, all clients.
    pub messages_sent: u64,
    /// Messages dropped from full client queues, all clients.
    pub client_dropped: u64,
    /// The connected clients and the last ended ones.
    pub clients: Vec<ClientStats>,
}

/// A queued message of one client.
#[derive(Debug, Clone)]
struct Item {
    subscription: u32,
    log_time_ns: u64,
    payload: Arc<[u8]>,
}

#[derive(Debug, Default)]
struct Queue {
    items: VecDeque<Item>,
    /// Subscription id per channel.
    subs: [Option<u32>; 5],
    sent: u64,
    dropped: u64,
}

#[derive(Debug)]
struct Client {
    addr: SocketAddr,
    connected_at_s: f64,
    queue: Mutex<Queue>,
    thread: Mutex<Option<std::thread::Thread>>,
}

impl Client {
    fn queue(&self) -> MutexGuard<'_, Queue> {
        self.queue.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn wake(&self) {
        if let Some(t) = self
            .thread
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
        {
            t.unpark();
        }
    }
}

#[derive(Debug, Default)]
struct Counters {
    served: AtomicU64,
    max_concurrent: AtomicU64,
    refused: AtomicU64,
    rejected: AtomicU64,
    timed_out: AtomicU64,
    evicted: AtomicU64,
    pending: AtomicU64,
    streamed: AtomicU64,
    feed_dropped: AtomicU64,
    sent: AtomicU64,
    client_dropped: AtomicU64,
}

#[derive(Debug)]
struct Shared {
    cfg: LiveSection,
    address: String,
    ctx: RunContext,
    session_id: String,
    started: Instant,
    stop: AtomicBool,
    /// Law code of the last record streamed (255: none yet), for `serverInfo`.
    law: AtomicU8,
    clients: Mutex<Vec<Arc<Client>>>,
    ended: Mutex<VecDeque<ClientStats>>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    n: Counters,
}

impl Shared {
    fn clients(&self) -> MutexGuard<'_, Vec<Arc<Client>>> {
        self.clients.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn server_info(&self) -> Value {
        let law = match self.law.load(Ordering::Relaxed) {
            255 => "unknown",
            code => channels::law_name(code),
        };
        json!({
            "op": "serverInfo",
            "name": format!("dualvd {} ({})", env!("CARGO_PKG_VERSION"), self.ctx.source),
            "capabilities": [],
            "metadata": {
                "source": self.ctx.source,
                "law": law,
                "simulated": self.ctx.simulated.to_string(),
                "rate_hz": self.cfg.rate_hz.to_string(),
            },
            "sessionId": self.session_id,
        })
    }

    fn snapshot(&self) -> LiveStats {
        let c = &self.n;
        let mut clients: Vec<ClientStats> = self
            .ended
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .cloned()
            .collect();
        let connected = self.clients();
        for cl in connected.iter() {
            let q = cl.queue();
            clients.push(ClientStats {
                address: cl.addr.to_string(),
                connected_at_s: cl.connected_at_s,
                disconnected_at_s: None,
                connected: true,
                end: None,
                sent: q.sent,
                dropped: q.dropped,
            });
        }
        LiveStats {
            address: self.address.clone(),
            rate_hz: self.cfg.rate_hz,
            max_clients: self.cfg.max_clients,
            client_backlog: self.cfg.client_backlog,
            clients_served: c.served.load(Ordering::Relaxed),
            clients_connected: connected.len() as u64,
            max_concurrent: c.max_concurrent.load(Ordering::Relaxed),
            refused: c.refused.load(Ordering::Relaxed),
            rejected: c.rejected.load(Ordering::Relaxed),
            handshakes_timed_out: c.timed_out.load(Ordering::Relaxed),
            handshakes_evicted: c.evicted.load(Ordering::Relaxed),
            handshakes_pending: c.pending.load(Ordering::Relaxed),
            records_streamed: c.streamed.load(Ordering::Relaxed),
            feed_dropped: c.feed_dropped.load(Ordering::Relaxed),
            messages_sent: c.sent.load(Ordering::Relaxed),
            client_dropped: c.client_dropped.load(Ordering::Relaxed),
            clients,
        }
    }
}

/// Reads the statistics of a running (or finished) stream, from any thread.
#[derive(Debug, Clone)]
pub struct LiveStatsSource(Arc<Shared>);

impl LiveStatsSource {
    pub fn snapshot(&self) -> LiveStats {
        self.0.snapshot()
    }
}

/// A record and the ring's running drop count, to the broadcaster.
type Fed = (TelemetryRecord, u64);

/// The running server (listening, accepting, broadcasting). Turn it into the writer's
/// [`RecordTap`] with [`LiveServer::feed`].
#[derive(Debug)]
pub struct LiveServer {
    shared: Arc<Shared>,
    local_addr: SocketAddr,
    tx: Option<SyncSender<Fed>>,
    accept: Option<JoinHandle<()>>,
    broadcaster: Option<JoinHandle<()>>,
}

impl LiveServer {
    /// Binds `cfg.address` and starts the accept and broadcaster threads.
    pub fn start(cfg: &LiveSection, ctx: RunContext) -> Result<LiveServer, String> {
        let listener = TcpListener::bind(&cfg.address).map_err(|e| {
            format!(
                "telemetry.live.address = \"{}\": cannot listen there: {e}",
                cfg.address
            )
        })?;
        let local_addr = listener
            .local_addr()
            .map_err(|e| format!("telemetry.live.address = \"{}\": {e}", cfg.address))?;
        listener
            .set_nonblocking(true)
            .map_err(|e| format!("telemetry.live.address = \"{}\": {e}", cfg.address))?;
        let now = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        let shared = Arc::new(Shared {
            cfg: cfg.clone(),
            address: local_addr.to_string(),
            ctx,
            session_id: format!("{}-{}", now.as_millis(), std::process::id()),
            started: Instant::now(),
            stop: AtomicBool::new(false),
            law: AtomicU8::new(255),
            clients: Mutex::new(Vec::new()),
            ended: Mutex::new(VecDeque::new()),
            threads: Mutex::new(Vec::new()),
            n: Counters::default(),
        });
        let (tx, rx) = sync_channel::<Fed>(FEED_CAPACITY);
        let s = Arc::clone(&shared);
        let broadcaster = spawn_helper("dualv-live-bcast", SMALL_STACK, move || {
            broadcast_loop(&s, &rx);
        })
        .map_err(|e| e.to_string())?;
        let s = Arc::clone(&shared);
        let accept = match spawn_helper("dualv-live-accept", SMALL_STACK, move || {
            accept_loop(&s, &listener);
        }) {
            Ok(a) => a,
            Err(e) => {
                drop(tx);
                let _ = broadcaster.join();
                return Err(e.to_string());
            }
        };
        let server = LiveServer {
            shared,
            local_addr,
            tx: Some(tx),
            accept: Some(accept),
            broadcaster: Some(broadcaster),
        };
        tracing::info!(
            "live telemetry: {} (Foxglove or Lichtblick: Open connection → Foxglove WebSocket → {}); read-only, at most {} clients, {} messages/s per channel",
            server.url(),
            server.url(),
            cfg.max_clients,
            cfg.rate_hz
        );
        Ok(server)
    }

    /// The bound address (the port resolved when the configuration said 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// `ws://HOST:PORT` to connect to.
    pub fn url(&self) -> String {
        format!("ws://{}", self.local_addr)
    }

    pub fn stats(&self) -> LiveStatsSource {
        LiveStatsSource(Arc::clone(&self.shared))
    }

    /// The writer thread's tap. Finishing it stops the server.
    pub fn feed(self) -> LiveFeed {
        LiveFeed {
            decimator: Decimator::new(self.shared.cfg.rate_hz),
            server: Some(self),
        }
    }

    /// Stops the threads: the broadcaster drains what was fed, the clients get what is
    /// queued (for a moment) and a close frame. Returns the problems (threads that did not
    /// stop in time).
    pub fn shutdown(&mut self) -> Vec<String> {
        let deadline = Instant::now() + JOIN_TIMEOUT;
        let mut problems = Vec::new();
        // Disconnecting the channel ends the broadcaster once it has drained it.
        drop(self.tx.take());
        if let Some(b) = self.broadcaster.take() {
            join_until(b, deadline, "broadcaster", &mut problems);
        }
        self.shared.stop.store(true, Ordering::Release);
        for c in self.shared.clients().iter() {
            c.wake();
        }
        if let Some(a) = self.accept.take() {
            join_until(a, deadline, "accept", &mut problems);
        }
        let threads: Vec<JoinHandle<()>> = std::mem::take(
            &mut *self
                .shared
                .threads
                .lock()
                .unwrap_or_else(|p| p.into_inner()),
        );
        for t in threads {
            join_until(t, deadline, "client", &mut problems);
        }
        let s = self.shared.snapshot();
        tracing::info!(
            "live telemetry ended: {} clients served (at most {} at once, {} refused at max_clients, {} handshakes rejected: {} past the {} s deadline, {} dropped at the cap of {} pending), {} records streamed, {} messages sent, {} dropped for slow clients, {} records dropped by the feed",
            s.clients_served,
            s.max_concurrent,
            s.refused,
            s.rejected,
            s.handshakes_timed_out,
            HANDSHAKE_DEADLINE.as_secs_f64(),
            s.handshakes_evicted,
            MAX_PENDING_HANDSHAKES,
            s.records_streamed,
            s.messages_sent,
            s.client_dropped,
            s.feed_dropped
        );
        problems
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        if self.tx.is_some() || self.accept.is_some() {
            let _ = self.shutdown();
        }
    }
}

fn join_until(h: JoinHandle<()>, deadline: Instant, what: &str, problems: &mut Vec<String>) {
    while !h.is_finished() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(2));
    }
    if h.is_finished() {
        if h.join().is_err() {
            let m = format!("live telemetry: the {what} thread panicked");
            tracing::error!("{m}");
            problems.push(m);
        }
    } else {
        let m = format!("live telemetry: the {what} thread did not stop in time: left behind");
        tracing::error!("{m}");
        problems.push(m);
    }
}

/// The writer thread's side of the stream (a [`RecordTap`]).
#[derive(Debug)]
pub struct LiveFeed {
    decimator: Decimator,
    server: Option<LiveServer>,
}

impl LiveFeed {
    pub fn stats(&self) -> Option<LiveStatsSource> {
        self.server.as_ref().map(LiveServer::stats)
    }
}

impl RecordTap for LiveFeed {
    fn record(&mut self, record: &TelemetryRecord, telemetry_dropped: u64) {
        let Some(server) = &self.server else {
            return;
        };
        if !self.decimator.take(record) {
            return;
        }
        let Some(tx) = &server.tx else {
            return;
        };
        match tx.try_send((*record, telemetry_dropped)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                server.shared.n.feed_dropped.fetch_add(1, Ordering::Relaxed);
            }
            Err(TrySendError::Disconnected(_)) => {}
        }
    }

    fn finish(&mut self, _end: LogEnd) -> Vec<String> {
        match self.server.take() {
            Some(mut s) => s.shutdown(),
            None => Vec::new(),
        }
    }
}

fn broadcast_loop(shared: &Shared, rx: &Receiver<Fed>) {
    let mut payloads: [Option<Arc<[u8]>>; 5] = Default::default();
    let mut buf = Vec::with_capacity(1024);
    loop {
        let (record, dropped) = match rx.recv_timeout(Duration::from_millis(100)) {
            Ok(f) => f,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        shared.n.streamed.fetch_add(1, Ordering::Relaxed);
        shared.law.store(record.law, Ordering::Relaxed);
        let clients: Vec<Arc<Client>> = shared.clients().clone();
        if clients.is_empty() {
            continue;
        }
        let log_time_ns = shared.ctx.log_time_ns(&record);
        payloads.fill(None);
        for c in &clients {
            let mut pushed = false;
            let mut q = c.queue();
            for ch in Channel::ALL {
                let Some(subscription) = q.subs[ch as usize] else {
                    continue;
                };
                let payload = payloads[ch as usize]
                    .get_or_insert_with(|| {
                        channels::encode(ch, &record, &shared.ctx, dropped, &mut buf);
                        Arc::from(buf.as_slice())
                    })
                    .clone();
                if q.items.len() >= shared.cfg.client_backlog as usize {
                    q.items.pop_front();
                    q.dropped += 1;
                    shared.n.client_dropped.fetch_add(1, Ordering::Relaxed);
                }
                q.items.push_back(Item {
                    subscription,
                    log_time_ns,
                    payload,
                });
                pushed = true;
            }
            drop(q);
            if pushed {
                c.wake();
            }
        }
    }
}

/// The run's [`RunContext`]: gain-set names from the configuration, `t_s = 0` now (or 0 for
/// simulated time).
pub fn run_context(
    cfg: &dualv_config::Config,
    source: &'static str,
    simulated: bool,
    wall_clock: bool,
) -> RunContext {
    RunContext {
        source,
        simulated,
        gain_sets: cfg.gains.keys().cloned().collect(),
        start_unix_ns: if wall_clock {
            SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        } else {
            0
        },
    }
}

/// Starts the stream when `[telemetry.live].enabled` (or `force`), and says on stdout
/// where to connect. `None` when off.
pub fn start_if_enabled(
    cfg: &dualv_config::Config,
    force: bool,
    ctx: RunContext,
) -> Result<Option<LiveServer>, String> {
    let live = &cfg.telemetry.live;
    if !(live.enabled || force) {
        return Ok(None);
    }
    let server = LiveServer::start(live, ctx)?;
    tracing::info!(
        "live telemetry on {url} (read-only): in Foxglove or Lichtblick, Open connection → Foxglove WebSocket → {url}",
        url = server.url()
    );
    Ok(Some(server))
}

#[cfg(test)]
mod tests;
