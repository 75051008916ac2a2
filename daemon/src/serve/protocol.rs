//! The control protocol, version 1 (`docs/control-protocol.md`): one JSON object per
//! line each way over the Unix stream socket. A request names its command in `cmd` and
//! carries the protocol version `v`; an optional `id` is echoed in the reply. A reply
//! always has `v`, `ok`, `cmd`; a refusal has `error` (`refused`, `bad-request`,
//! `unavailable`) and `message`.
//!
//! Strict: a key twice in an object is a bad request (serde_json alone keeps the last
//! one silently: `{"cmd":"status","cmd":"estop"}` would estop), unknown fields are bad
//! requests, and a bad-request reply names the `cmd` once it was recognised.

use serde::Deserialize;
use serde_json::{Value, json};

/// The protocol version this daemon speaks.
pub const PROTOCOL_VERSION: u64 = 1;

/// Longest request line accepted (bytes, newline included); a longer one is answered
/// with `bad-request` and the connection is closed.
pub const MAX_LINE_BYTES: usize = 64 * 1024;

/// Largest trajectory text a `run` may carry in `trajectory_toml` (bytes): half the line
/// limit, leaving room for the JSON escaping of its newlines and quotes (a 64-waypoint
/// trajectory is about 3 kB). `dualvd ctl run --trajectory FILE` refuses a larger file.
pub const MAX_TRAJECTORY_BYTES: usize = 32 * 1024;

/// A request, after the envelope (`v`, `id`) is taken off.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(tag = "cmd", rename_all = "kebab-case", deny_unknown_fields)]
pub enum Request {
    Status,
    Enable,
    Disable,
    Hold,
    MoveTo {
        x_m: f64,
        y_m: f64,
        theta_deg: f64,
        #[serde(default)]
        duration_s: Option<f64>,
    },
    Run {
        #[serde(default)]
        law: Option<String>,
        #[serde(default)]
        gains: Option<String>,
        #[serde(default)]
        cycles: Option<u32>,
        /// The text of a TOML file with a `[trajectory]` section (the client reads the
        /// file; the daemon opens no path for a client).
        #[serde(default)]
        trajectory_toml: Option<String>,
        /// The file's name, for the messages and `command.json`.
        #[serde(default)]
        trajectory_name: Option<String>,
    },
    Stop,
    Estop,
    FaultReset,
    Runs,
    /// Back into the box from a pose just outside it (`docs/service.md`); without
    /// `confirm` it is refused with what it would do.
    Recover {
        #[serde(default)]
        confirm: bool,
    },
}

impl Request {
    pub fn name(&self) -> &'static str {
        match self {
            Request::Status => "status",
            Request::Enable => "enable",
            Request::Disable => "disable",
            Request::Hold => "hold",
            Request::MoveTo { .. } => "move-to",
            Request::Run { .. } => "run",
            Request::Stop => "stop",
            Request::Estop => "estop",
            Request::FaultReset => "fault-reset",
            Request::Runs => "runs",
            Request::Recover { .. } => "recover",
        }
    }
}

/// Why a request failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// Understood, and refused: validation or state. Nothing changed.
    Refused,
    /// Not a valid request (JSON, fields, version, line too long). Nothing changed.
    BadRequest,
    /// The control loop did not answer (ending, or stalled).
    Unavailable,
}

impl ErrorKind {
    pub fn as_str(self) -> &'static str {
        match self {
            ErrorKind::Refused => "refused",
            ErrorKind::BadRequest => "bad-request",
            ErrorKind::Unavailable => "unavailable",
        }
    }
}

/// Every command name, as `cmd` spells it.
pub const COMMANDS: [&str; 11] = [
    "status",
    "enable",
    "disable",
    "hold",
    "move-to",
    "run",
    "stop",
    "estop",
    "fault-reset",
    "runs",
    "recover",
];

/// The fields each command allows besides `v`, `id` and `cmd`.
fn fields_of(cmd: &str) -> &'static [&'static str] {
    match cmd {
        "move-to" => &["x_m", "y_m", "theta_deg", "duration_s"],
        "recover" => &["confirm"],
        "run" => &[
            "law",
            "gains",
            "cycles",
            "trajectory_toml",
            "trajectory_name",
        ],
        _ => &[],
    }
}

/// A parsed line: the request and its `id`, or the error reply to send.
pub fn parse_line(line: &[u8]) -> Result<(Request, Value), Value> {
    let bad = |cmd: &str, id: &Value, message: String| {
        error_reply(cmd, id, ErrorKind::BadRequest, &message)
    };
    let text = std::str::from_utf8(line)
        .map_err(|_| bad("?", &Value::Null, "the request is not UTF-8".into()))?;
    let mut value = super::strict_json::from_str(text.trim()).map_err(|e| {
        bad(
            "?",
            &Value::Null,
            format!("the request is not valid JSON: {e}"),
        )
    })?;
    let Some(object) = value.as_object_mut() else {
        return Err(bad(
            "?",
            &Value::Null,
            "the request must be a JSON object".into(),
        ));
    };
    let id = object.remove("id").unwrap_or(Value::Null);
    let cmd = object
        .get("cmd")
        .and_then(Value::as_str)
        .and_then(|c| COMMANDS.iter().find(|k| **k == c).copied());
    let name = cmd.unwrap_or("?");
    match object.remove("v") {
        Some(v) if v.as_u64() == Some(PROTOCOL_VERSION) => {}
        Some(v) => {
            return Err(bad(
                name,
                &id,
                format!(
                    "protocol version {v} is not supported; this daemon speaks v = {PROTOCOL_VERSION}"
                ),
            ));
        }
        None => {
            return Err(bad(
                name,
                &id,
                format!("the request has no protocol version: add \"v\": {PROTOCOL_VERSION}"),
            ));
        }
    }
    if let Some(cmd) = cmd {
        if cmd == "run" && object.contains_key("trajectory") {
            return Err(bad(
                name,
                &id,
                "`trajectory` (a path) is not accepted: the daemon opens no file for a client; send the file's text in `trajectory_toml` and its name in `trajectory_name` (`dualvd ctl run --trajectory FILE` does)".into(),
            ));
        }
        // serde ignores unknown fields of unit variants in an internally tagged enum: check.
        let allowed = fields_of(cmd);
        if let Some(extra) = object
            .keys()
            .find(|k| k.as_str() != "cmd" && !allowed.contains(&k.as_str()))
        {
            return Err(bad(
                name,
                &id,
                format!(
                    "invalid request: unknown field `{}`, expected one of {allowed:?}",
                    super::strict_json::shorten(extra)
                ),
            ));
        }
    }
    let request: Request = serde_json::from_value(value)
        .map_err(|e| bad(name, &id, format!("invalid request: {e}")))?;
    Ok((request, id))
}

/// `{"v":1,"ok":true,"cmd":…,"id":…}` plus `fields`.
pub fn ok_reply(cmd: &str, id: &Value, fields: Value) -> Value {
    let mut reply = json!({"v": PROTOCOL_VERSION, "ok": true, "cmd": cmd});
    if !id.is_null() {
        reply["id"] = id.clone();
    }
    if let (Some(r), Value::Object(f)) = (reply.as_object_mut(), fields) {
        r.extend(f);
    }
    reply
}

/// `{"v":1,"ok":false,"cmd":…,"error":…,"message":…}`.
pub fn error_reply(cmd: &str, id: &Value, kind: ErrorKind, message: &str) -> Value {
    let mut reply = json!({
        "v": PROTOCOL_VERSION,
        "ok": false,
        "cmd": cmd,
        "error": kind.as_str(),
        "message": message,
    });
    if !id.is_null() {
        reply["id"] = id.clone();
    }
    reply
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_parse_and_garbage_is_answered() {
        let (r, id) =
            parse_line(br#"{"v":1,"cmd":"move-to","x_m":0.01,"y_m":0,"theta_deg":5,"id":7}"#)
                .expect("valid");
        assert_eq!(
            r,
            Request::MoveTo {
                x_m: 0.01,
                y_m: 0.0,
                theta_deg: 5.0,
                duration_s: None
            }
        );
        assert_eq!(id, json!(7));
        assert_eq!(
            parse_line(br#"{"v":1,"cmd":"recover","confirm":true}"#).map(|r| r.0),
            Ok(Request::Recover { confirm: true })
        );
        assert_eq!(
            parse_line(br#"{"v":1,"cmd":"recover"}"#).map(|r| r.0),
            Ok(Request::Recover { confirm: false })
        );
        assert!(parse_line(br#"{"v":1,"cmd":"recover","confirm":"yes"}"#).is_err());
        assert!(matches!(
            parse_line(br#"{"v":1,"cmd":"run","cycles":2}"#),
            Ok((
                Request::Run {
                    cycles: Some(2),
                    ..
                },
                _
            ))
        ));
        for bad in [
            &b"garbage"[..],
            br#"{"cmd":"status"}"#,
            br#"{"v":2,"cmd":"status"}"#,
            br#"{"v":1,"cmd":"fly"}"#,
            br#"{"v":1,"cmd":"enable","force":true}"#,
            br#"[1,2]"#,
            b"\xff\xfe",
        ] {
            let e = parse_line(bad).expect_err("refused");
            assert_eq!(e["ok"], false);
            assert_eq!(e["error"], "bad-request", "{e}");
        }
    }

    #[test]
    fn duplicate_keys_are_a_bad_request_not_the_last_one_wins() {
        let e = parse_line(br#"{"v":1,"cmd":"status","cmd":"estop"}"#).expect_err("refused");
        assert_eq!(e["error"], "bad-request", "{e}");
        let m = e["message"].as_str().expect("message");
        assert!(m.contains("duplicate key `cmd`"), "{m}");
        let e = parse_line(br#"{"v":1,"v":1,"cmd":"estop"}"#).expect_err("refused");
        assert_eq!(e["error"], "bad-request", "{e}");
    }

    #[test]
    fn bad_requests_name_the_command_once_it_is_recognised() {
        for (line, cmd) in [
            (
                &br#"{"v":1,"cmd":"move-to","x_m":"a","y_m":0,"theta_deg":0}"#[..],
                "move-to",
            ),
            (br#"{"v":1,"cmd":"move-to","x_m":0}"#, "move-to"),
            (br#"{"v":1,"cmd":"enable","force":true}"#, "enable"),
            (br#"{"v":2,"cmd":"estop"}"#, "estop"),
            (br#"{"cmd":"run"}"#, "run"),
            (br#"{"v":1,"cmd":"fly"}"#, "?"),
            (b"garbage", "?"),
        ] {
            let e = parse_line(line).expect_err("refused");
            assert_eq!(e["error"], "bad-request", "{e}");
            assert_eq!(e["cmd"], cmd, "{e}");
        }
    }

    #[test]
    fn a_run_carries_the_trajectory_text_never_a_path() {
        let (r, _) = parse_line(
            br#"{"v":1,"cmd":"run","trajectory_toml":"[trajectory]\n","trajectory_name":"t.toml"}"#,
        )
        .expect("valid");
        assert!(matches!(
            r,
            Request::Run {
                trajectory_toml: Some(_),
                trajectory_name: Some(_),
                ..
            }
        ));
        let e =
            parse_line(br#"{"v":1,"cmd":"run","trajectory":"/etc/shadow"}"#).expect_err("a path");
        assert_eq!(e["error"], "bad-request");
        assert_eq!(e["cmd"], "run");
        let m = e["message"].as_str().expect("message");
        assert!(
            m.contains("trajectory_toml") && m.contains("opens no file"),
            "{m}"
        );
    }
}
