//! `dualvd simulate --live`: says where to connect and logs its clients as `run` does
//! (issue 18, item 7).

use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use tungstenite::Message;
use tungstenite::client::IntoClientRequest;

#[test]
fn simulate_live_prints_the_url_and_logs_a_client_connecting_and_leaving() {
    let dir = std::env::temp_dir().join(format!("dualv-sim-live-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    // A free port of the kernel's choosing: the URL printed is the only way to find it.
    let cfg = include_str!("../../config/dual-v.toml").replacen(
        "address = \"127.0.0.1:8765\"",
        "address = \"127.0.0.1:0\"",
        1,
    );
    assert!(
        cfg.contains("127.0.0.1:0"),
        "the shipped [telemetry.live] address moved"
    );
    let cfg_path = dir.join("live.toml");
    std::fs::write(&cfg_path, cfg).expect("config");
    let out = dir.join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_dualvd"))
        .args([
            "simulate",
            "--live",
            "--paced",
            "--duration",
            "4",
            "--config",
        ])
        .arg(&cfg_path)
        .arg("--out")
        .arg(&out)
        .env("NO_COLOR", "1")
        .env_remove("RUST_LOG")
        .env_remove("JOURNAL_STREAM")
        .env_remove("INVOCATION_ID")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("dualvd runs");
    let (tx, rx) = mpsc::channel::<String>();
    let stderr = child.stderr.take().expect("stderr");
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    let mut lines = Vec::new();
    let url = loop {
        // Hang guard: the stream starts before the simulation.
        let Ok(line) = rx.recv_timeout(Duration::from_secs(30)) else {
            let _ = child.kill();
            panic!("no ws:// address printed; stderr so far: {lines:#?}");
        };
        lines.push(line.clone());
        if let Some(at) = line.find("ws://127.0.0.1:") {
            let url: String = line[at..]
                .chars()
                .take_while(|c| !c.is_whitespace() && *c != ',' && *c != ')')
                .collect();
            if !url.ends_with(":0") {
                break url;
            }
        }
    };
    let host = url.trim_start_matches("ws://").to_owned();
    let tcp = TcpStream::connect(&host).expect("connect");
    tcp.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut req = url.as_str().into_client_request().expect("request");
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        tungstenite::http::HeaderValue::from_static("foxglove.websocket.v1"),
    );
    let (mut ws, _) = tungstenite::client(req, tcp).expect("handshake");
    let local = ws.get_ref().local_addr().expect("local addr").to_string();
    match ws.read().expect("serverInfo") {
        Message::Text(t) => assert!(t.as_str().contains("\"serverInfo\""), "{t}"),
        other => panic!("expected serverInfo, got {other:?}"),
    }
    ws.close(None).expect("close");
    while ws.read().is_ok() {}
    drop(ws);
    let status = child.wait().expect("wait");
    reader.join().expect("reader");
    lines.extend(rx.try_iter());
    let text = lines.join("\n");
    assert!(status.success(), "{text}");
    assert!(
        text.contains(&format!("client {local} connected")),
        "the connect is logged: {text}"
    );
    assert!(
        text.contains(&format!(
            "client {local} disconnected (closed by the client)"
        )),
        "the end is logged: {text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
