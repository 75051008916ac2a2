use super::client::handle_text;
use super::*;
use crate::control::sequencer::RunState;
use std::io;
use std::net::TcpStream;
use tungstenite::Message;
use tungstenite::client::IntoClientRequest;
use tungstenite::protocol::WebSocket;
use tungstenite::protocol::frame::coding::CloseCode;

pub(super) fn cfg(max_clients: u32, backlog: u32) -> LiveSection {
    LiveSection {
        enabled: true,
        address: "127.0.0.1:0".into(),
        rate_hz: 200.0,
        max_clients,
        client_backlog: backlog,
    }
}

pub(super) fn ctx() -> RunContext {
    crate::telemetry::fixtures::ctx(&["soft"], 1_000_000_000)
}

fn rec(cycle: u64, t_s: f64) -> TelemetryRecord {
    TelemetryRecord {
        cycle,
        t_s,
        state: RunState::Running as u8,
        ..TelemetryRecord::default()
    }
}

type Ws = WebSocket<tungstenite::stream::MaybeTlsStream<TcpStream>>;

fn connect(addr: SocketAddr) -> Result<Ws, tungstenite::Error> {
    let mut req = format!("ws://{addr}").into_client_request()?;
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        tungstenite::http::HeaderValue::from_static(SUBPROTOCOL),
    );
    let (ws, resp) = tungstenite::connect(req)?;
    assert_eq!(
        resp.headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some(SUBPROTOCOL)
    );
    Ok(ws)
}

/// The Foxglove app's current name for the protocol is accepted and echoed; an
/// unknown one is not.
#[test]
fn the_sdk_subprotocol_name_is_accepted_too() {
    let server = LiveServer::start(&cfg(2, 16), ctx()).expect("start");
    let mut req = format!("ws://{}", server.local_addr())
        .into_client_request()
        .expect("request");
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1.1, foxglove.sdk.v1"),
    );
    let (mut ws, resp) = tungstenite::connect(req).expect("handshake");
    assert_eq!(
        resp.headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some(SUBPROTOCOL_SDK)
    );
    assert_eq!(read_json(&mut ws)["op"], "serverInfo");
    let mut req = format!("ws://{}", server.local_addr())
        .into_client_request()
        .expect("request");
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1.1"),
    );
    assert!(
        tungstenite::connect(req).is_err(),
        "v1.1 alone must be refused"
    );
}

pub(super) fn read_json<S: io::Read + io::Write>(ws: &mut WebSocket<S>) -> Value {
    match ws.read().expect("read") {
        Message::Text(t) => serde_json::from_str(t.as_str()).expect("json"),
        other => panic!("expected text, got {other:?}"),
    }
}

fn subscribe_all(ws: &mut Ws) {
    let subs: Vec<Value> = (1..=5)
        .map(|c| json!({"id": 100 + c, "channelId": c}))
        .collect();
    ws.send(Message::text(
        json!({"op": "subscribe", "subscriptions": subs}).to_string(),
    ))
    .expect("subscribe");
}

pub(super) fn wait_for(mut f: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !f() {
        assert!(t0.elapsed() < Duration::from_secs(5), "timed out");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn message_data_frames_are_laid_out_as_the_spec_says() {
    let mut out = vec![9, 9];
    message_data_frame(0x0403_0201, 0x0c0b_0a09_0807_0605, b"{}", &mut out);
    assert_eq!(out, [1, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, b'{', b'}']);
    let adv = advertise_json();
    let chans = adv["channels"].as_array().expect("channels");
    assert_eq!(chans.len(), 5);
    assert_eq!(chans[0]["id"], 1);
    assert_eq!(chans[0]["topic"], "/dualv/state");
    assert_eq!(chans[4]["encoding"], "json");
    assert_eq!(chans[4]["schemaEncoding"], "jsonschema");
}

#[test]
fn decimation_keeps_the_first_record_the_rate_and_every_state_change() {
    let mut d = Decimator::new(200.0);
    let mut kept = Vec::new();
    // 1 kHz records (10 kHz, telemetry_every 10) for 1 s.
    for k in 0..1000u64 {
        let mut r = rec(k * 10, k as f64 * 1e-3);
        if k >= 503 {
            r.state = RunState::Stopping as u8;
        }
        if k == 777 {
            r.fault = 4;
        }
        if d.take(&r) {
            kept.push(k);
        }
    }
    assert_eq!(kept[0], 0);
    assert!(kept.contains(&503), "a state change is kept");
    assert!(
        kept.contains(&777) && kept.contains(&778),
        "a fault and its end"
    );
    let regular = kept.iter().filter(|k| *k % 5 == 0).count();
    assert_eq!(regular, 200, "every 5th record: 200 Hz");
    assert_eq!(kept.len(), 203);
    // Time going back (a new experiment) restarts the schedule.
    assert!(d.take(&rec(0, 0.0001)));
}

#[test]
fn a_client_that_never_reads_does_not_hold_up_the_others() {
    // A backlog for the whole test (50 records x 5 channels): with 8, a client thread
    // not run for two records (4 ms) lost messages, the fast client's as much as the
    // slow one's: on a loaded 2-core host, 3 runs in 20 once other socket tests ran
    // beside it (even ones without a server). The slow client never fills its queue
    // either way: the kernel's socket buffers take its 250 messages (a queue's drops
    // are tested in `drop_oldest_counts_per_client`).
    let server = LiveServer::start(&cfg(4, 256), ctx()).expect("start");
    let addr = server.local_addr();
    let stats = server.stats();
    let mut feed = server.feed();
    let mut fast = connect(addr).expect("fast");
    let mut slow = connect(addr).expect("slow");
    for ws in [&mut fast, &mut slow] {
        let info = read_json(ws);
        assert_eq!(info["op"], "serverInfo");
        assert_eq!(info["capabilities"], json!([]));
        assert_eq!(info["metadata"]["source"], "run");
        assert!(info["sessionId"].is_string());
        assert_eq!(read_json(ws)["op"], "advertise");
        subscribe_all(ws);
    }
    // Both connected and subscribed to the five channels.
    wait_for(|| {
        let cl = stats.0.clients();
        cl.len() == 2
            && cl
                .iter()
                .all(|c| c.queue().subs.iter().all(Option::is_some))
    });
    // The slow client never reads; the fast one gets everything, in order.
    let mut got = 0;
    if let tungstenite::stream::MaybeTlsStream::Plain(t) = fast.get_mut() {
        t.set_read_timeout(Some(Duration::from_secs(5))).ok();
    }
    let total = 50u64;
    let reader = std::thread::spawn(move || {
        let mut frames = Vec::new();
        while frames.len() < (total * 5) as usize {
            match fast.read() {
                Ok(Message::Binary(b)) => frames.push(b.to_vec()),
                Ok(_) => {}
                Err(e) => {
                    return Err(format!("fast client: {e} after {} frames", frames.len()));
                }
            }
        }
        Ok(frames)
    });
    for k in 0..total {
        feed.record(&rec(k, k as f64 * 0.01), 0);
        std::thread::sleep(Duration::from_millis(2));
    }
    let frames = reader
        .join()
        .expect("reader")
        .unwrap_or_else(|e| panic!("{e}; the stream's statistics: {:?}", stats.snapshot()));
    for f in &frames {
        assert_eq!(f[0], OP_MESSAGE_DATA);
        let sub = u32::from_le_bytes(f[1..5].try_into().expect("4"));
        assert!((101..=105).contains(&sub));
        let v: Value = serde_json::from_slice(&f[13..]).expect("payload");
        assert!(v["t_s"].is_number());
        got += 1;
    }
    assert_eq!(got, 250);
    let problems = feed.finish(LogEnd::Complete);
    assert!(problems.is_empty(), "{problems:?}");
    let s = stats.snapshot();
    assert_eq!(s.clients_served, 2);
    assert_eq!(s.records_streamed, total);
    assert_eq!(s.feed_dropped, 0);
    assert!(s.clients.iter().all(|c| !c.connected));
    drop(slow);
}

#[test]
fn drop_oldest_counts_per_client() {
    let client = Client {
        addr: "127.0.0.1:1".parse().expect("addr"),
        connected_at_s: 0.0,
        queue: Mutex::new(Queue::default()),
        thread: Mutex::new(None),
    };
    client.queue().subs = [Some(1), None, None, None, Some(5)];
    let shared = Shared {
        cfg: cfg(4, 3),
        address: String::new(),
        ctx: ctx(),
        session_id: String::new(),
        started: Instant::now(),
        stop: AtomicBool::new(false),
        law: AtomicU8::new(255),
        clients: Mutex::new(vec![Arc::new(client)]),
        ended: Mutex::new(VecDeque::new()),
        threads: Mutex::new(Vec::new()),
        n: Counters::default(),
    };
    let (tx, rx) = sync_channel::<Fed>(16);
    for k in 0..4u64 {
        tx.send((rec(k, k as f64), 0)).expect("send");
    }
    drop(tx);
    broadcast_loop(&shared, &rx);
    let c = Arc::clone(&shared.clients()[0]);
    let q = c.queue();
    // 4 records x 2 channels = 8 messages into a queue of 3: the 5 oldest dropped.
    assert_eq!(q.items.len(), 3);
    assert_eq!(q.dropped, 5);
    assert_eq!(shared.n.client_dropped.load(Ordering::Relaxed), 5);
    // The newest kept: record 3's two messages, after record 2's last.
    let times: Vec<u64> = q.items.iter().map(|i| i.log_time_ns).collect();
    assert_eq!(times, [3_000_000_000, 4_000_000_000, 4_000_000_000]);
    assert_eq!(q.items[2].subscription, 5);
}

#[test]
fn more_than_max_clients_are_refused_with_503_and_others_without_the_subprotocol() {
    let server = LiveServer::start(&cfg(1, 16), ctx()).expect("start");
    let addr = server.local_addr();
    let stats = server.stats();
    let mut feed = server.feed();
    let mut first = connect(addr).expect("first");
    assert_eq!(read_json(&mut first)["op"], "serverInfo");
    match connect(addr) {
        Err(tungstenite::Error::Http(resp)) => {
            assert_eq!(resp.status().as_u16(), 503);
            let body =
                String::from_utf8_lossy(resp.body().as_deref().unwrap_or_default()).into_owned();
            assert!(body.contains("max_clients"), "{body}");
        }
        other => panic!("expected 503, got {:?}", other.map(|_| ())),
    }
    // No subprotocol: refused too.
    match tungstenite::connect(format!("ws://{addr}")) {
        Err(tungstenite::Error::Http(resp)) => assert_eq!(resp.status().as_u16(), 400),
        other => panic!("expected 400, got {:?}", other.map(|_| ())),
    }
    // Read-only: a parameter request gets the warning.
    first
        .send(Message::text(r#"{"op":"setParameters","parameters":[]}"#))
        .expect("send");
    loop {
        let m = read_json(&mut first);
        if m["op"] == "status" {
            assert_eq!(m["level"], 1);
            assert!(m["message"].as_str().expect("msg").contains(READ_ONLY));
            break;
        }
    }
    let s = stats.snapshot();
    assert_eq!(s.refused, 1);
    assert_eq!(s.rejected, 1);
    // Once the first is gone, a new client gets in.
    drop(first);
    wait_for(|| stats.snapshot().clients_connected == 0);
    let mut again = connect(addr).expect("again");
    assert_eq!(read_json(&mut again)["op"], "serverInfo");
    assert!(feed.finish(LogEnd::Complete).is_empty());
    // The close frame of the shutdown.
    loop {
        match again.read() {
            Ok(Message::Close(Some(f))) => {
                assert_eq!(f.code, CloseCode::Away);
                break;
            }
            Ok(_) => {}
            Err(e) => panic!("no close frame: {e}"),
        }
    }
    assert_eq!(stats.snapshot().clients_served, 2);
}

#[test]
fn subscriptions_are_checked_and_unsubscribing_purges_the_queue() {
    let client = Client {
        addr: "127.0.0.1:1".parse().expect("addr"),
        connected_at_s: 0.0,
        queue: Mutex::new(Queue::default()),
        thread: Mutex::new(None),
    };
    let r = handle_text(
        &client,
        r#"{"op":"subscribe","subscriptions":[{"id":7,"channelId":1},{"id":7,"channelId":2},{"id":8,"channelId":1},{"id":9,"channelId":6}]}"#,
    );
    // Reused id, channel already subscribed, no such channel: three warnings.
    assert_eq!(r.len(), 3, "{r:?}");
    assert!(r.iter().all(|m| m["op"] == "status" && m["level"] == 1));
    assert_eq!(client.queue().subs, [Some(7), None, None, None, None]);
    client.queue().items.push_back(Item {
        subscription: 7,
        log_time_ns: 1,
        payload: Arc::from(&b"{}"[..]),
    });
    assert!(handle_text(&client, r#"{"op":"unsubscribe","subscriptionIds":[7]}"#).is_empty());
    assert_eq!(client.queue().subs, [None; 5]);
    assert!(
        client.queue().items.is_empty(),
        "nothing queued under a freed id"
    );
    for op in [
        "advertise",
        "publish",
        "getParameters",
        "subscribeConnectionGraph",
        "fetchAsset",
    ] {
        let r = handle_text(&client, &format!(r#"{{"op":"{op}"}}"#));
        assert_eq!(r.len(), 1);
        assert_eq!(r[0]["level"], 1);
        assert!(
            r[0]["message"]
                .as_str()
                .expect("msg")
                .starts_with(READ_ONLY)
        );
    }
    assert_eq!(handle_text(&client, "not json")[0]["level"], 2);
}

#[test]
fn a_bind_error_names_the_key_and_the_address() {
    let first = LiveServer::start(&cfg(1, 16), ctx()).expect("start");
    let taken = LiveSection {
        address: first.local_addr().to_string(),
        ..cfg(1, 16)
    };
    let e = LiveServer::start(&taken, ctx()).expect_err("in use");
    assert!(e.contains("telemetry.live.address"), "{e}");
    assert!(e.contains(&first.local_addr().to_string()), "{e}");
}
