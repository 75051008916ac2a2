//! The command thread: one `poll(2)` loop owning the listening socket and every
//! connection (SCHED_OTHER). Why `poll` and not `mio`: one thread, at most
//! [`MAX_CONNECTIONS`] + 2 descriptors, level-triggered readiness and a millisecond
//! timeout are all it needs; `libc` is a dependency already, and `poll` adds no crate,
//! no registration state to keep in step with the connections, and no hidden threads.
//!
//! Reads are non-blocking into bounded per-connection buffers ([`MAX_LINE_BYTES`] for
//! one line); each complete line is parsed at once:
//! - `estop` and `stop` are put on the stop line right then ([`StopLine`]: atomics, no
//!   lock, no queue), and their replies are sent once the status snapshot shows them
//!   taken (the poll timeout is 1 ms while one is pending; nothing sleeps);
//! - `status` is answered from the snapshot;
//! - every other command goes to the one worker thread ([`super::worker`]) through a
//!   bounded channel; a full channel is answered `unavailable` at once.
//!
//! A connection has [`REQUEST_DEADLINE`] from its accept, or from its previous reply, to
//! send a whole line (a total deadline: a byte a second does not extend it); a client
//! that leaves a reply unread for [`WRITE_DEADLINE`] is closed. At most
//! [`MAX_CONNECTIONS`] are open; a new one at the cap evicts the oldest connection with
//! no request in progress, so `estop`, `stop` and `status` are never refused for
//! capacity by idle or slow clients. A hang-up marks the connection's command in the
//! worker cancelled (dropped before it is queued); a stop already on the line stays.
//!
//! This thread does not log (a slow journal must not hold it), except the first failure
//! of an episode of failing `accept`s; what it did is counted in the status's `socket`.
//! It never waits for the status reader's lock (shared with the worker): it keeps the
//! last snapshot it read. The `status` reply takes the experiment registry's lock and
//! the live stream's statistics lock, each held elsewhere only for a copy.

use std::collections::VecDeque;
use std::io::{self, Read, Write};
use std::os::fd::AsRawFd;
use std::os::unix::net::{UnixListener, UnixStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::commands::{ACK_TIMEOUT, CommandSide, Reply};
use super::protocol::{ErrorKind, MAX_LINE_BYTES, Request, error_reply, ok_reply, parse_line};
use super::status::Snapshot;
use super::stopline::{StopKind, StopStamp};
use super::worker::{Done, Job, Origin, WORKER_QUEUE};

/// Most connections open at once (the oldest idle one is evicted for a new one).
pub const MAX_CONNECTIONS: usize = 256;
/// Time to send a whole request line, from the accept or from the previous reply.
pub const REQUEST_DEADLINE: Duration = Duration::from_secs(5);
/// A reply left unread this long closes the connection.
pub const WRITE_DEADLINE: Duration = Duration::from_secs(5);
/// Requests of one connection awaiting their replies; further lines are not read before.
pub const MAX_PIPELINED: usize = 8;
/// Unsent reply bytes above which a connection's further requests are not read.
const OUT_HIGH_WATER: usize = 64 * 1024;
/// Poll timeout while a stop reply waits for the snapshot (ms), and otherwise.
const STOP_POLL_MS: i32 = 1;
const IDLE_POLL_MS: i32 = 250;
/// One read; at most [`READS_PER_WAKE`] of them per connection per wake-up (fairness).
const READ_CHUNK: usize = 16 * 1024;
const READS_PER_WAKE: usize = 4;

/// What the command thread has done with connections (the status's `socket`).
#[derive(Debug, Default, Clone, Copy)]
pub struct SocketStats {
    pub open: usize,
    pub accepted: u64,
    pub closed_by_deadline: u64,
    pub closed_not_reading: u64,
    pub evicted: u64,
    pub refused_at_capacity: u64,
    pub worker_busy: u64,
    pub cancelled_by_hangup: u64,
    pub stops_requested: u64,
}

impl SocketStats {
    fn json(&self) -> Value {
        json!({
            "connections": self.open,
            "max_connections": MAX_CONNECTIONS,
            "request_deadline_s": REQUEST_DEADLINE.as_secs_f64(),
            "accepted": self.accepted,
            "closed_by_deadline": self.closed_by_deadline,
            "closed_not_reading": self.closed_not_reading,
            "evicted": self.evicted,
            "refused_at_capacity": self.refused_at_capacity,
            "worker_busy": self.worker_busy,
            "cancelled_by_hangup": self.cancelled_by_hangup,
            "stops_requested": self.stops_requested,
        })
    }
}

/// A request of a connection, in the order its reply must go out.
#[derive(Debug)]
enum Pending {
    Ready(Value),
    Stop {
        kind: StopKind,
        seq: u64,
        queued_at: u64,
        id: Value,
        since: Instant,
    },
    /// Not handed to the worker yet (one job per connection at a time).
    Waiting {
        request: Request,
        id: Value,
        stamp: StopStamp,
    },
    InWorker {
        cancelled: Arc<AtomicBool>,
    },
}

#[derive(Debug)]
struct Conn {
    stream: UnixStream,
    generation: u64,
    opened: Instant,
    /// The whole next line must have arrived by then (while nothing is pending or
    /// unsent: from the accept, or from the last reply written out).
    deadline: Instant,
    inbuf: Vec<u8>,
    /// Bytes of `inbuf` already searched for a newline.
    scanned: usize,
    out: Vec<u8>,
    written: usize,
    last_progress: Instant,
    pending: VecDeque<Pending>,
    read_eof: bool,
    /// Close once the output is flushed (a line too long).
    closing: bool,
}

impl Conn {
    fn new(stream: UnixStream, generation: u64, now: Instant) -> Self {
        Self {
            stream,
            generation,
            opened: now,
            deadline: now + REQUEST_DEADLINE,
            inbuf: Vec::new(),
            scanned: 0,
            out: Vec::new(),
            written: 0,
            last_progress: now,
            pending: VecDeque::new(),
            read_eof: false,
            closing: false,
        }
    }

    fn unsent(&self) -> usize {
        self.out.len() - self.written
    }

    fn wants_read(&self) -> bool {
        !self.read_eof
            && !self.closing
            && self.pending.len() < MAX_PIPELINED
            && self.unsent() < OUT_HIGH_WATER
    }

    fn interest(&self) -> libc::c_short {
        let mut events = 0;
        if self.wants_read() {
            events |= libc::POLLIN;
        }
        if self.unsent() > 0 {
            events |= libc::POLLOUT;
        }
        events
    }

    /// Nothing in progress: nothing pending, nothing unsent.
    fn idle(&self) -> bool {
        self.pending.is_empty() && self.unsent() == 0
    }

    fn queue_reply(&mut self, reply: &Value, now: Instant) {
        if self.unsent() == 0 {
            self.out.clear();
            self.written = 0;
            self.last_progress = now;
        }
        if serde_json::to_writer(&mut self.out, reply).is_err() {
            self.out.extend_from_slice(b"{}");
        }
        self.out.push(b'\n');
        self.deadline = now + REQUEST_DEADLINE;
    }

    /// Writes what it can; `Err` when the peer is gone.
    fn flush(&mut self, now: Instant) -> io::Result<()> {
        while self.unsent() > 0 {
            match (&self.stream).write(&self.out[self.written..]) {
                Ok(0) => return Err(io::ErrorKind::WriteZero.into()),
                Ok(n) => {
                    self.written += n;
                    self.last_progress = now;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(e),
            }
        }
        if self.written > 0 {
            // All out: the time for the next request starts now.
            self.deadline = now + REQUEST_DEADLINE;
        }
        self.out.clear();
        self.written = 0;
        Ok(())
    }

    /// One best-effort line before a close (never waited for).
    fn farewell(&self, message: &str) {
        let mut bytes = serde_json::to_vec(&error_reply(
            "?",
            &Value::Null,
            ErrorKind::Unavailable,
            message,
        ))
        .unwrap_or_default();
        bytes.push(b'\n');
        let _ = (&self.stream).write(&bytes);
    }

    /// The next complete line, if any (without its newline); `Err` for a line too long.
    fn next_line(&mut self) -> Result<Option<Vec<u8>>, ()> {
        match self.inbuf[self.scanned..].iter().position(|b| *b == b'\n') {
            Some(pos) => {
                let end = self.scanned + pos;
                self.scanned = 0;
                let mut line: Vec<u8> = self.inbuf.drain(..=end).collect();
                line.pop();
                if line.len() > MAX_LINE_BYTES {
                    return Err(());
                }
                Ok(Some(line))
            }
            None => {
                self.scanned = self.inbuf.len();
                if self.inbuf.len() > MAX_LINE_BYTES {
                    return Err(());
                }
                Ok(None)
            }
        }
    }
}

/// What the loop shares with every connection's handling.
#[derive(Debug)]
struct Env {
    side: Arc<CommandSide>,
    jobs: SyncSender<Job>,
    stats: SocketStats,
    /// The latest status snapshot this thread could read (it never waits for the
    /// reader's lock, which the worker takes too).
    snap: Snapshot,
}

fn reply_value(cmd: &str, id: &Value, reply: Reply) -> Value {
    match reply {
        Ok(fields) => ok_reply(cmd, id, fields),
        Err((kind, message)) => error_reply(cmd, id, kind, &message),
    }
}

impl Env {
    /// The snapshot now, or the last one read if the worker holds the reader.
    fn refresh(&mut self) -> Snapshot {
        if let Some(s) = self.side.try_snapshot() {
            self.snap = s;
        }
        self.snap
    }

    fn status_reply(&mut self, id: &Value) -> Value {
        let snap = self.refresh();
        let mut status = self.side.status_json(&snap);
        status["socket"] = self.stats.json();
        ok_reply("status", id, json!({ "status": status }))
    }

    /// A stop onto the line, now: the snapshot's cycle first, then the request, so that
    /// `taken_at_cycle >= queued_at_cycle` (an older snapshot, if the worker holds the
    /// reader, can only make the reported delay longer, never shorter).
    fn fire(&mut self, kind: StopKind, id: Value) -> Pending {
        let queued_at = self.refresh().cycle;
        let seq = self.side.stops.request(kind);
        self.stats.stops_requested += 1;
        Pending::Stop {
            kind,
            seq,
            queued_at,
            id,
            since: Instant::now(),
        }
    }

    fn on_line(&mut self, line: &[u8]) -> Pending {
        match parse_line(line) {
            Err(reply) => Pending::Ready(reply),
            Ok((Request::Status, id)) => Pending::Ready(self.status_reply(&id)),
            Ok((Request::Estop, id)) => self.fire(StopKind::Estop, id),
            Ok((Request::Stop, id)) => self.fire(StopKind::Stop, id),
            Ok((request, id)) => Pending::Waiting {
                request,
                id,
                stamp: self.side.stops.stamp(),
            },
        }
    }

    /// Parse the complete lines of `c`, as far as its pipeline allows.
    fn take_lines(&mut self, c: &mut Conn) {
        while c.pending.len() < MAX_PIPELINED && !c.closing {
            match c.next_line() {
                Ok(Some(line)) if line.iter().all(u8::is_ascii_whitespace) => {}
                Ok(Some(line)) => {
                    let p = self.on_line(&line);
                    c.pending.push_back(p);
                }
                Ok(None) => break,
                Err(()) => {
                    c.inbuf = Vec::new();
                    c.scanned = 0;
                    c.closing = true;
                    c.pending.push_back(Pending::Ready(error_reply(
                        "?",
                        &Value::Null,
                        ErrorKind::BadRequest,
                        &format!(
                            "request line longer than {MAX_LINE_BYTES} bytes; closing the connection"
                        ),
                    )));
                }
            }
        }
    }

    /// Replies in order: ready ones out, stops once taken, the next job to the worker.
    fn advance(&mut self, c: &mut Conn, origin: Origin, snap: &Snapshot, now: Instant) {
        while let Some(front) = c.pending.front_mut() {
            let ready = match front {
                Pending::Ready(_) => None,
                Pending::Stop {
                    kind,
                    seq,
                    queued_at,
                    id,
                    since,
                } => {
                    let reply = match self.side.stop_reply(*kind, *seq, *queued_at, snap) {
                        Some(r) => r,
                        None if now.duration_since(*since) > ACK_TIMEOUT => {
                            Err(CommandSide::stop_timeout(*kind))
                        }
                        None => break,
                    };
                    Some(reply_value(kind.name(), id, reply))
                }
                Pending::Waiting { .. } => {
                    let Some(Pending::Waiting { request, id, stamp }) = c.pending.pop_front()
                    else {
                        break;
                    };
                    let name = request.name();
                    let cancelled = Arc::new(AtomicBool::new(false));
                    let job = Job {
                        origin,
                        request,
                        id: id.clone(),
                        stamp,
                        cancelled: Arc::clone(&cancelled),
                    };
                    let next = match self.jobs.try_send(job) {
                        Ok(()) => Pending::InWorker { cancelled },
                        Err(TrySendError::Full(_)) => {
                            self.stats.worker_busy += 1;
                            Pending::Ready(error_reply(
                                name,
                                &id,
                                ErrorKind::Unavailable,
                                &format!(
                                    "busy: another command is being validated ({WORKER_QUEUE} more waiting); nothing was done, send it again"
                                ),
                            ))
                        }
                        Err(TrySendError::Disconnected(_)) => Pending::Ready(error_reply(
                            name,
                            &id,
                            ErrorKind::Unavailable,
                            "the command worker has stopped (the daemon is ending)",
                        )),
                    };
                    c.pending.push_front(next);
                    continue;
                }
                Pending::InWorker { .. } => break,
            };
            if let Some(v) = ready {
                *front = Pending::Ready(v);
            }
            if let Some(Pending::Ready(v)) = c.pending.pop_front() {
                c.queue_reply(&v, now);
            }
        }
    }

    /// Everything a connection can do now; `false` when it must close.
    fn service(&mut self, c: &mut Conn, origin: Origin, snap: &Snapshot, now: Instant) -> bool {
        loop {
            let before = (c.pending.len(), c.inbuf.len(), c.out.len());
            self.take_lines(c);
            self.advance(c, origin, snap, now);
            if (c.pending.len(), c.inbuf.len(), c.out.len()) == before {
                break;
            }
        }
        c.flush(now).is_ok()
    }

    /// Reads what `c` sent (bounded); `false` when the peer is gone or broken.
    fn read(&mut self, c: &mut Conn) -> bool {
        let mut buf = [0u8; READ_CHUNK];
        for _ in 0..READS_PER_WAKE {
            if !c.wants_read() {
                break;
            }
            match (&c.stream).read(&mut buf) {
                Ok(0) => {
                    // Half-closed (or gone: the hang-up says): the replies still go out; a
                    // line cut by the end is dropped.
                    c.read_eof = true;
                    break;
                }
                Ok(n) => {
                    c.inbuf.extend_from_slice(&buf[..n]);
                    self.take_lines(c);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => return false,
            }
        }
        true
    }

    /// The peer has gone: a stop among its last lines still goes on the line (it was
    /// sent); everything else it asked for is dropped.
    fn hang_up(&mut self, c: &mut Conn) {
        let mut buf = [0u8; READ_CHUNK];
        let mut budget = MAX_LINE_BYTES + READ_CHUNK;
        while budget > 0 {
            match (&c.stream).read(&mut buf) {
                Ok(n) if n > 0 => {
                    c.inbuf.extend_from_slice(&buf[..n]);
                    budget = budget.saturating_sub(n);
                }
                _ => break,
            }
        }
        while let Ok(Some(line)) = c.next_line() {
            match parse_line(&line) {
                Ok((Request::Estop, id)) => drop(self.fire(StopKind::Estop, id)),
                Ok((Request::Stop, id)) => drop(self.fire(StopKind::Stop, id)),
                Ok((request, id)) if !matches!(request, Request::Status) => {
                    self.drop_request(request, id);
                }
                _ => {}
            }
        }
    }

    /// A request of a client that has gone, never handed to the worker: counted, and
    /// passed to the worker already cancelled so that it logs the drop (this thread
    /// does not log); when the worker's channel is full it is only counted.
    fn drop_request(&mut self, request: Request, id: Value) {
        self.stats.cancelled_by_hangup += 1;
        let _ = self.jobs.try_send(Job {
            origin: Origin {
                slot: usize::MAX,
                generation: 0,
            },
            request,
            id,
            stamp: StopStamp::default(),
            cancelled: Arc::new(AtomicBool::new(true)),
        });
    }

    /// Closes `c`: its command in the worker is marked cancelled.
    fn close(&mut self, c: Conn) {
        for p in c.pending {
            match p {
                Pending::InWorker { cancelled } => {
                    cancelled.store(true, Ordering::Release);
                    self.stats.cancelled_by_hangup += 1;
                }
                Pending::Waiting { request, id, .. } => self.drop_request(request, id),
                _ => {}
            }
        }
        self.stats.open = self.stats.open.saturating_sub(1);
    }
}

/// The command thread's state.
#[derive(Debug)]
pub struct EventLoop {
    listener: UnixListener,
    wake: UnixStream,
    done: Receiver<Done>,
    conns: Vec<Option<Conn>>,
    next_generation: u64,
    /// After EMFILE and the like, the listener is left alone until then.
    accept_pause_until: Option<Instant>,
    accept_failing: bool,
    env: Env,
    stop: Arc<AtomicBool>,
}

fn ms_until(now: Instant, at: Instant) -> i32 {
    let d = at.saturating_duration_since(now);
    i32::try_from(d.as_millis() + 1).unwrap_or(i32::MAX)
}

impl EventLoop {
    pub fn new(
        side: Arc<CommandSide>,
        listener: UnixListener,
        wake: UnixStream,
        jobs: SyncSender<Job>,
        done: Receiver<Done>,
        stop: Arc<AtomicBool>,
    ) -> Self {
        Self {
            listener,
            wake,
            done,
            conns: Vec::new(),
            next_generation: 0,
            accept_pause_until: None,
            accept_failing: false,
            env: Env {
                snap: side.snapshot(),
                side,
                jobs,
                stats: SocketStats::default(),
            },
            stop,
        }
    }

    /// Until [`CommandThread::stop`](super::socket::CommandThread::stop).
    pub fn run(mut self) {
        let mut fds: Vec<libc::pollfd> = Vec::with_capacity(MAX_CONNECTIONS + 2);
        let mut slots: Vec<usize> = Vec::with_capacity(MAX_CONNECTIONS);
        while !self.stop.load(Ordering::Acquire) {
            let now = Instant::now();
            self.timers(now);
            let timeout = self.timeout_ms(now);
            fds.clear();
            slots.clear();
            let listen = self.accept_pause_until.is_none_or(|t| now >= t);
            let pollfd = |fd, events| libc::pollfd {
                fd,
                events,
                revents: 0,
            };
            fds.push(pollfd(
                self.listener.as_raw_fd(),
                if listen { libc::POLLIN } else { 0 },
            ));
            fds.push(pollfd(self.wake.as_raw_fd(), libc::POLLIN));
            for (i, c) in self.conns.iter().enumerate() {
                if let Some(c) = c {
                    fds.push(pollfd(c.stream.as_raw_fd(), c.interest()));
                    slots.push(i);
                }
            }
            // SAFETY: `fds` is a valid array of `fds.len()` pollfd structures.
            let n = unsafe { libc::poll(fds.as_mut_ptr(), fds.len() as libc::nfds_t, timeout) };
            if n < 0 {
                let e = io::Error::last_os_error();
                if e.kind() != io::ErrorKind::Interrupted {
                    tracing::warn!("command socket: poll failed: {e}");
                    std::thread::sleep(Duration::from_millis(10));
                }
                continue;
            }
            if fds[1].revents != 0 {
                let mut sink = [0u8; 256];
                while matches!((&self.wake).read(&mut sink), Ok(n) if n > 0) {}
            }
            self.collect_done();
            for (k, slot) in slots.iter().enumerate() {
                let revents = fds[k + 2].revents;
                if revents != 0 {
                    self.on_events(*slot, revents);
                }
            }
            if fds[0].revents & libc::POLLIN != 0 {
                self.accept_all();
            }
            self.service_all();
        }
        for slot in 0..self.conns.len() {
            if let Some(c) = self.conns[slot].take() {
                self.env.close(c);
            }
        }
    }

    fn origin(&self, slot: usize) -> Option<Origin> {
        self.conns[slot].as_ref().map(|c| Origin {
            slot,
            generation: c.generation,
        })
    }

    fn close_slot(&mut self, slot: usize) {
        if let Some(c) = self.conns[slot].take() {
            self.env.close(c);
        }
    }

    /// Worker replies into their connections (a reply for a closed one is dropped).
    fn collect_done(&mut self) {
        while let Ok(done) = self.done.try_recv() {
            let Some(Some(c)) = self.conns.get_mut(done.origin.slot) else {
                continue;
            };
            if c.generation != done.origin.generation {
                continue;
            }
            if let Some(front @ Pending::InWorker { .. }) = c.pending.front_mut() {
                *front = Pending::Ready(done.reply);
            }
        }
    }

    fn on_events(&mut self, slot: usize, revents: libc::c_short) {
        let Some(c) = self.conns[slot].as_mut() else {
            return;
        };
        let close = if revents & (libc::POLLERR | libc::POLLNVAL) != 0 {
            true
        } else if revents & libc::POLLHUP != 0 {
            // Gone both ways (a half-close is POLLIN and a read of 0): no reply can
            // reach it.
            self.env.hang_up(c);
            true
        } else {
            revents & libc::POLLIN != 0 && !self.env.read(c)
        };
        if close {
            self.close_slot(slot);
        }
    }

    fn service_all(&mut self) {
        let snap = self.env.refresh();
        let now = Instant::now();
        for slot in 0..self.conns.len() {
            let Some(origin) = self.origin(slot) else {
                continue;
            };
            let Some(c) = self.conns[slot].as_mut() else {
                continue;
            };
            if !self.env.service(c, origin, &snap, now) {
                self.close_slot(slot);
            }
        }
    }

    /// Deadlines, unread replies, connections that are done.
    fn timers(&mut self, now: Instant) {
        for slot in 0..self.conns.len() {
            let Some(c) = self.conns[slot].as_ref() else {
                continue;
            };
            let close = if c.idle() && !c.closing && now >= c.deadline {
                self.env.stats.closed_by_deadline += 1;
                c.farewell(&format!(
                    "no complete request line within {} s: closing the connection",
                    REQUEST_DEADLINE.as_secs()
                ));
                true
            } else if c.unsent() > 0 && now.duration_since(c.last_progress) > WRITE_DEADLINE {
                self.env.stats.closed_not_reading += 1;
                true
            } else {
                // Done: everything answered and written, and nothing more will be read.
                c.idle() && (c.closing || c.read_eof)
            };
            if close {
                self.close_slot(slot);
            }
        }
    }

    fn timeout_ms(&self, now: Instant) -> i32 {
        let mut t = IDLE_POLL_MS;
        if let Some(at) = self.accept_pause_until {
            t = t.min(ms_until(now, at));
        }
        for c in self.conns.iter().flatten() {
            if c.pending.iter().any(|p| matches!(p, Pending::Stop { .. })) {
                t = t.min(STOP_POLL_MS);
            }
            if c.idle() {
                t = t.min(ms_until(now, c.deadline));
            }
            if c.unsent() > 0 {
                t = t.min(ms_until(now, c.last_progress + WRITE_DEADLINE));
            }
        }
        t
    }

    fn accept_all(&mut self) {
        self.accept_pause_until = None;
        for _ in 0..64 {
            match self.listener.accept() {
                Ok((stream, _)) => {
                    self.accept_failing = false;
                    self.admit(stream);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    // EMFILE, ENFILE, ENOMEM: the listener stays readable; leave it alone
                    // for a moment instead of spinning. Logged once per episode.
                    if !self.accept_failing {
                        tracing::warn!("command socket: accept failed: {e} (retrying every 50 ms)");
                        self.accept_failing = true;
                    }
                    self.accept_pause_until = Some(Instant::now() + Duration::from_millis(50));
                    return;
                }
            }
        }
    }

    /// A new connection; at the cap, the oldest one without a request in progress goes.
    fn admit(&mut self, stream: UnixStream) {
        if stream.set_nonblocking(true).is_err() {
            return;
        }
        if self.env.stats.open >= MAX_CONNECTIONS {
            let victim = (0..self.conns.len())
                .filter(|i| self.conns[*i].as_ref().is_some_and(Conn::idle))
                .min_by_key(|i| self.conns[*i].as_ref().map(|c| c.opened));
            match victim {
                Some(v) => {
                    if let Some(c) = self.conns[v].as_ref() {
                        c.farewell(&format!(
                            "closing: {MAX_CONNECTIONS} connections are open and this one, the oldest without a request in progress, makes room for a new one"
                        ));
                    }
                    self.close_slot(v);
                    self.env.stats.evicted += 1;
                }
                None => {
                    self.env.stats.refused_at_capacity += 1;
                    let c = Conn::new(stream, 0, Instant::now());
                    c.farewell(&format!(
                        "too many clients: {MAX_CONNECTIONS} connections all have a request in progress"
                    ));
                    return;
                }
            }
        }
        self.next_generation += 1;
        let c = Conn::new(stream, self.next_generation, Instant::now());
        match self.conns.iter().position(Option::is_none) {
            Some(i) => self.conns[i] = Some(c),
            None => self.conns.push(Some(c)),
        }
        self.env.stats.open += 1;
        self.env.stats.accepted += 1;
    }
}
