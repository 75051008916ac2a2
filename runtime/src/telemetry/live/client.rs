//! One client of the live stream after its handshake: its thread on a non-blocking socket,
//! reading `subscribe`/`unsubscribe` and writing its own queue only while the socket takes
//! it, and its end (close frame, reason, report).

use std::io;
use std::net::{SocketAddr, TcpStream};
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::Value;
use tungstenite::handshake::server::ErrorResponse;
use tungstenite::protocol::frame::coding::CloseCode;
use tungstenite::protocol::{CloseFrame, WebSocket, WebSocketConfig};
use tungstenite::{Error as WsError, Message};

use super::channels::CHANNELS;
use super::{
    CLOSE_GRACE, Client, ClientStats, Item, KEPT_CLIENT_REPORTS, Queue, READ_ONLY, Shared,
    WRITE_BATCH, advertise_json, message_data_frame, status_json,
};
use crate::rt::thread::{SMALL_STACK, spawn_helper};

pub(super) fn error_response(status: u16, reason: String) -> ErrorResponse {
    let mut r = ErrorResponse::new(Some(reason));
    *r.status_mut() = tungstenite::http::StatusCode::from_u16(status)
        .unwrap_or(tungstenite::http::StatusCode::BAD_REQUEST);
    r
}

pub(super) fn ws_config() -> WebSocketConfig {
    WebSocketConfig::default()
        .read_buffer_size(16 * 1024)
        .write_buffer_size(64 * 1024)
        .max_write_buffer_size(8 << 20)
        .max_message_size(Some(1 << 20))
        .max_frame_size(Some(1 << 20))
}

/// A completed handshake: the client thread takes the socket over (non-blocking already).
pub(super) fn client_connected(
    shared: &Arc<Shared>,
    ws: WebSocket<TcpStream>,
    addr: SocketAddr,
    n: u64,
) {
    let client = Arc::new(Client {
        addr,
        connected_at_s: shared.started.elapsed().as_secs_f64(),
        queue: Mutex::new(Queue::default()),
        thread: Mutex::new(None),
    });
    let concurrent = {
        let mut cl = shared.clients();
        cl.push(Arc::clone(&client));
        cl.len() as u64
    };
    shared.n.served.fetch_add(1, Ordering::Relaxed);
    shared
        .n
        .max_concurrent
        .fetch_max(concurrent, Ordering::Relaxed);
    tracing::info!("live telemetry: client {addr} connected ({concurrent} now)");
    let s = Arc::clone(shared);
    let c = Arc::clone(&client);
    match spawn_helper(&format!("dualv-live-{n}"), SMALL_STACK, move || {
        *c.thread.lock().unwrap_or_else(|p| p.into_inner()) = Some(std::thread::current());
        let end = serve_client(&s, &c, ws);
        client_ended(&s, &c, end);
    }) {
        Ok(h) => s_threads(shared).push(h),
        Err(e) => {
            tracing::error!("live telemetry: {e}");
            client_ended(shared, &client, format!("not served: {e}"));
        }
    }
}

/// Kernel send buffer per client (Linux doubles it): without a bound, autotuning lets a
/// client that stops reading park megabytes in the kernel, uncounted; with it, the backlog
/// is in the client's queue, bounded by `client_backlog` and counted when dropped. 128 KiB
/// is ~0.4 s of the full stream at 200 Hz.
const SEND_BUFFER_BYTES: libc::c_int = 128 * 1024;

pub(super) fn bound_send_buffer(stream: &TcpStream) {
    use std::os::fd::AsRawFd;
    let size = SEND_BUFFER_BYTES;
    // SAFETY: a valid socket descriptor and a c_int option of the right size.
    let rc = unsafe {
        libc::setsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&raw const size).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        tracing::debug!("live telemetry: SO_SNDBUF: {}", io::Error::last_os_error());
    }
}

pub(super) fn s_threads(shared: &Shared) -> MutexGuard<'_, Vec<JoinHandle<()>>> {
    let mut t = shared.threads.lock().unwrap_or_else(|p| p.into_inner());
    t.retain(|h| !h.is_finished());
    t
}

pub(super) fn client_ended(shared: &Shared, client: &Arc<Client>, end: String) {
    shared.clients().retain(|c| !Arc::ptr_eq(c, client));
    let q = client.queue();
    let now = shared.started.elapsed().as_secs_f64();
    tracing::info!(
        "live telemetry: client {} disconnected ({end}) after {:.1} s: {} messages sent, {} dropped from its full queue",
        client.addr,
        now - client.connected_at_s,
        q.sent,
        q.dropped
    );
    let report = ClientStats {
        address: client.addr.to_string(),
        connected_at_s: client.connected_at_s,
        disconnected_at_s: Some(now),
        connected: false,
        end: Some(end),
        sent: q.sent,
        dropped: q.dropped,
    };
    let mut ended = shared.ended.lock().unwrap_or_else(|p| p.into_inner());
    if ended.len() >= KEPT_CLIENT_REPORTS {
        ended.pop_front();
    }
    ended.push_back(report);
}

/// How a closed connection ended: after our close frame, or by the client.
pub(super) fn closed_by(we_were_closing: bool) -> String {
    if we_were_closing {
        "closed by dualvd".into()
    } else {
        "closed by the client".into()
    }
}

pub(super) fn would_block(e: &WsError) -> bool {
    matches!(e, WsError::Io(io) if io.kind() == io::ErrorKind::WouldBlock)
}

/// The client's connection, until it ends; returns how it ended.
pub(super) fn serve_client(
    shared: &Shared,
    client: &Client,
    mut ws: WebSocket<TcpStream>,
) -> String {
    for m in [shared.server_info(), advertise_json()] {
        if let Err(e) = ws.write(Message::text(m.to_string()))
            && !would_block(&e)
        {
            return format!("lost: {e}");
        }
    }
    let mut pending = true;
    let mut frame = Vec::with_capacity(1024);
    let mut batch: Vec<Item> = Vec::with_capacity(WRITE_BATCH);
    let mut closing: Option<Instant> = None;
    loop {
        let mut busy = false;
        // What the client says.
        loop {
            match ws.read() {
                Ok(Message::Text(t)) => {
                    busy = true;
                    let replies = handle_text(client, t.as_str());
                    if !pending {
                        for r in replies {
                            let _ = ws.write(Message::text(r.to_string()));
                        }
                    }
                }
                Ok(Message::Binary(_)) => {
                    busy = true;
                    if !pending {
                        let m = status_json(
                            1,
                            &format!(
                                "{READ_ONLY}: binary client messages (publish, service calls) are not supported"
                            ),
                        );
                        let _ = ws.write(Message::text(m.to_string()));
                    }
                }
                Ok(_) => busy = true,
                Err(e) if would_block(&e) => break,
                Err(WsError::ConnectionClosed | WsError::AlreadyClosed) => {
                    return closed_by(closing.is_some());
                }
                Err(e) => return format!("lost: {e}"),
            }
        }
        // What it is sent: only when the socket took the previous batch.
        if !pending && ws.can_write() {
            {
                let mut q = client.queue();
                let n = q.items.len().min(WRITE_BATCH);
                batch.extend(q.items.drain(..n));
            }
            let mut sent = 0u64;
            let mut lost = 0u64;
            for it in batch.drain(..) {
                message_data_frame(it.subscription, it.log_time_ns, &it.payload, &mut frame);
                match ws.write(Message::binary(frame.clone())) {
                    Ok(()) => sent += 1,
                    Err(e) if would_block(&e) => sent += 1,
                    Err(WsError::WriteBufferFull(_)) => lost += 1,
                    Err(WsError::ConnectionClosed | WsError::AlreadyClosed) => {
                        return "closed by the client".into();
                    }
                    Err(e) => return format!("lost: {e}"),
                }
            }
            if sent + lost > 0 {
                busy = true;
                let mut q = client.queue();
                q.sent += sent;
                q.dropped += lost;
                drop(q);
                shared.n.sent.fetch_add(sent, Ordering::Relaxed);
                shared.n.client_dropped.fetch_add(lost, Ordering::Relaxed);
            }
        }
        match ws.flush() {
            Ok(()) => pending = false,
            Err(e) if would_block(&e) => pending = true,
            Err(WsError::ConnectionClosed | WsError::AlreadyClosed) => {
                return closed_by(closing.is_some());
            }
            Err(e) => return format!("lost: {e}"),
        }
        if shared.stop.load(Ordering::Acquire) {
            let since = *closing.get_or_insert_with(Instant::now);
            let drained = !pending && client.queue().items.is_empty();
            if ws.can_write() && (drained || since.elapsed() > CLOSE_GRACE) {
                let _ = ws.close(Some(CloseFrame {
                    code: CloseCode::Away,
                    reason: "dualvd: the stream ended".into(),
                }));
            }
            if since.elapsed() > 2 * CLOSE_GRACE {
                return "closed by dualvd (no close reply)".into();
            }
        }
        if !busy {
            std::thread::park_timeout(if pending || closing.is_some() {
                Duration::from_millis(2)
            } else {
                Duration::from_millis(20)
            });
        }
    }
}

/// A text message from the client: the replies (status messages) to send.
pub(super) fn handle_text(client: &Client, text: &str) -> Vec<Value> {
    let msg: Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return vec![status_json(2, &format!("invalid JSON message: {e}"))],
    };
    let op = msg.get("op").and_then(Value::as_str).unwrap_or("");
    let mut replies = Vec::new();
    match op {
        "subscribe" => {
            let subs = msg
                .get("subscriptions")
                .and_then(Value::as_array)
                .cloned()
                .unwrap_or_default();
            let mut q = client.queue();
            for s in subs {
                let id = s
                    .get("id")
                    .and_then(Value::as_u64)
                    .and_then(|v| u32::try_from(v).ok());
                let ch = s.get("channelId").and_then(Value::as_u64);
                let (Some(id), Some(ch)) = (id, ch) else {
                    replies.push(status_json(2, &format!("invalid subscription: {s}")));
                    continue;
                };
                let Some(index) = (1..=CHANNELS.len() as u64)
                    .contains(&ch)
                    .then(|| (ch - 1) as usize)
                else {
                    replies.push(status_json(1, &format!("subscribe: no channel {ch}")));
                    continue;
                };
                if q.subs.contains(&Some(id)) {
                    replies.push(status_json(
                        1,
                        &format!("subscribe: subscription id {id} is already in use: ignored"),
                    ));
                    continue;
                }
                if q.subs[index].is_some() {
                    replies.push(status_json(
                        1,
                        &format!("subscribe: channel {ch} is already subscribed: ignored"),
                    ));
                    continue;
                }
                q.subs[index] = Some(id);
            }
        }
        "unsubscribe" => {
            let ids: Vec<u64> = msg
                .get("subscriptionIds")
                .and_then(Value::as_array)
                .map(|a| a.iter().filter_map(Value::as_u64).collect())
                .unwrap_or_default();
            let mut q = client.queue();
            for id in ids {
                let Ok(id) = u32::try_from(id) else { continue };
                for s in &mut q.subs {
                    if *s == Some(id) {
                        *s = None;
                    }
                }
                // An id may be reused after unsubscribing: nothing queued under it stays.
                q.items.retain(|it| it.subscription != id);
            }
        }
        "" => replies.push(status_json(2, "invalid message: no `op`")),
        other => replies.push(status_json(
            1,
            &format!("{READ_ONLY}: `{other}` is not supported"),
        )),
    }
    replies
}
