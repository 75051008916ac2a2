//! The telemetry channels shared by the MCAP recordings and the live Foxglove stream:
//! their topics, JSON schemas, and the encoding of one [`TelemetryRecord`] into one JSON
//! message per channel. One definition, so a recording and the live view never disagree.
//!
//! Messages are JSON (`messageEncoding = "json"`, `schemaEncoding = "jsonschema"`, as the
//! MCAP well-known encodings and the Foxglove WebSocket protocol define them). Field names
//! are flat scalars named like the CSV columns (`q1_rad`, `tau1_nm`, …) so that Foxglove's
//! Plot panel (`/dualv/joints.tau1_nm`) and PlotJuggler (`/dualv/joints/tau1_nm`) address
//! them without array indexing. A non-finite value is written `null` (JSON has no NaN).
//!
//! Encoding writes into a caller-owned `Vec<u8>` that is cleared, not reallocated, once it
//! has grown to a message's size: the writer threads allocate nothing per message.

use std::io::Write;

use dualv_controller::LawKind;

use crate::control::TelemetryRecord;
use crate::control::sequencer::RunState;

/// The five channels, in a fixed order (`Channel as usize` indexes [`CHANNELS`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Channel {
    State = 0,
    Pose = 1,
    Joints = 2,
    Estimates = 3,
    Timing = 4,
}

impl Channel {
    pub const ALL: [Channel; 5] = [
        Channel::State,
        Channel::Pose,
        Channel::Joints,
        Channel::Estimates,
        Channel::Timing,
    ];

    pub fn def(self) -> &'static ChannelDef {
        &CHANNELS[self as usize]
    }
}

/// A channel as advertised: topic, schema name and JSON schema.
#[derive(Debug)]
pub struct ChannelDef {
    pub topic: &'static str,
    pub schema_name: &'static str,
    /// JSON Schema (draft 2020-12) of the message.
    pub schema: &'static str,
}

/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";

pub static CHANNELS: [ChannelDef; 5] = [
    ChannelDef {
        topic: "/dualv/state",
        schema_name: "dualv.State",
        schema: r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dualv.State","description":"Run state, fault and active law of one cycle.","type":"object","properties":{"t_s":{"type":"number","description":"time since the run started (s)"},"cycle":{"type":"integer","description":"control cycle index"},"state":{"type":"string","description":"Init, Enabled, Holding, Approach, Running, Stopping, Disabled, Fault, Idle, Moving"},"state_code":{"type":"integer"},"fault":{"type":"string","description":"none, or the fault class"},"fault_code":{"type":"integer","description":"0 = none; 1..8 safety checks, 9 = emergency stop"},"law":{"type":"string"},"gain_set":{"type":"string"},"source":{"type":"string","description":"run, serve or simulate"},"simulated":{"type":"boolean","description":"true when the drives are the simulated plant (mock or offline)"}},"required":["t_s","cycle","state","state_code","fault","fault_code","law","gain_set","source","simulated"]}"#,
    },
    ChannelDef {
        topic: "/dualv/pose",
        schema_name: "dualv.Pose",
        schema: r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dualv.Pose","description":"Measured (forward kinematics of the measured joints) and desired pose of the plate, and the tracking error e = desired - measured.","type":"object","properties":{"t_s":{"type":"number","description":"s"},"cycle":{"type":"integer"},"x_m":{"type":["number","null"],"description":"m"},"y_m":{"type":["number","null"],"description":"m"},"theta_rad":{"type":["number","null"],"description":"rad"},"xd_m":{"type":["number","null"],"description":"m"},"yd_m":{"type":["number","null"],"description":"m"},"thetad_rad":{"type":["number","null"],"description":"rad"},"ex_m":{"type":["number","null"],"description":"xd - x (m)"},"ey_m":{"type":["number","null"],"description":"yd - y (m)"},"etheta_rad":{"type":["number","null"],"description":"thetad - theta (rad)"},"exy_m":{"type":["number","null"],"description":"sqrt(ex^2 + ey^2) (m)"}},"required":["t_s","cycle","x_m","y_m","theta_rad","xd_m","yd_m","thetad_rad","ex_m","ey_m","etheta_rad","exy_m"]}"#,
    },
    ChannelDef {
        topic: "/dualv/joints",
        schema_name: "dualv.Joints",
        schema: r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dualv.Joints","description":"Measured and desired joint angles, the commanded torques and the law's RISE and feedforward parts (before the torque clamp and the start/stop ramp).","type":"object","properties":{"t_s":{"type":"number","description":"s"},"cycle":{"type":"integer"},"q1_rad":{"type":["number","null"]},"q2_rad":{"type":["number","null"]},"q3_rad":{"type":["number","null"]},"q4_rad":{"type":["number","null"]},"qd1_rad":{"type":["number","null"],"description":"desired"},"qd2_rad":{"type":["number","null"]},"qd3_rad":{"type":["number","null"]},"qd4_rad":{"type":["number","null"]},"tau1_nm":{"type":["number","null"],"description":"commanded torque (N m)"},"tau2_nm":{"type":["number","null"]},"tau3_nm":{"type":["number","null"]},"tau4_nm":{"type":["number","null"]},"tau_rise1_nm":{"type":["number","null"],"description":"RISE feedback part (N m)"},"tau_rise2_nm":{"type":["number","null"]},"tau_rise3_nm":{"type":["number","null"]},"tau_rise4_nm":{"type":["number","null"]},"tau_ff1_nm":{"type":["number","null"],"description":"model-based feedforward part (N m)"},"tau_ff2_nm":{"type":["number","null"]},"tau_ff3_nm":{"type":["number","null"]},"tau_ff4_nm":{"type":["number","null"]}},"required":["t_s","cycle","q1_rad","q2_rad","q3_rad","q4_rad","qd1_rad","qd2_rad","qd3_rad","qd4_rad","tau1_nm","tau2_nm","tau3_nm","tau4_nm","tau_rise1_nm","tau_rise2_nm","tau_rise3_nm","tau_rise4_nm","tau_ff1_nm","tau_ff2_nm","tau_ff3_nm","tau_ff4_nm"]}"#,
    },
    ChannelDef {
        topic: "/dualv/estimates",
        schema_name: "dualv.Estimates",
        schema: r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dualv.Estimates","description":"The adaptive law's estimates of the travelling plate's lumped mass and inertia (the nominal values for a non-adaptive law).","type":"object","properties":{"t_s":{"type":"number","description":"s"},"cycle":{"type":"integer"},"m_tp_hat_kg":{"type":["number","null"],"description":"kg"},"i_tp_hat_kgm2":{"type":["number","null"],"description":"kg m^2"}},"required":["t_s","cycle","m_tp_hat_kg","i_tp_hat_kgm2"]}"#,
    },
    ChannelDef {
        topic: "/dualv/timing",
        schema_name: "dualv.Timing",
        schema: r#"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"dualv.Timing","description":"Timing of the control cycle and telemetry losses.","type":"object","properties":{"t_s":{"type":"number","description":"s"},"cycle":{"type":"integer"},"wake_latency_us":{"type":["number","null"],"description":"wake-up latency after the deadline (us); 0 offline"},"compute_us":{"type":["number","null"],"description":"time from wake-up to the torque written (us); 0 offline"},"overruns":{"type":"integer","description":"cycles that missed their deadline since the start"},"telemetry_dropped":{"type":"integer","description":"records the telemetry ring dropped since the start (slow writer)"}},"required":["t_s","cycle","wake_latency_us","compute_us","overruns","telemetry_dropped"]}"#,
    },
];

/// What a record does not carry but a message needs: constant for a run.
#[derive(Debug, Clone)]
pub struct RunContext {
    /// `run`, `serve` or `simulate`.
    pub source: &'static str,
    /// True when the drives are the simulated plant (mock drive or offline simulation).
    pub simulated: bool,
    /// Gain-set names, indexed by [`TelemetryRecord::gain_set`].
    pub gain_sets: Vec<String>,
    /// Unix time of `t_s = 0`, ns (0 for offline runs: their time is simulated time).
    pub start_unix_ns: u64,
}

impl RunContext {
    /// The message time of a record: `start_unix_ns + t_s`, ns.
    pub fn log_time_ns(&self, r: &TelemetryRecord) -> u64 {
        let t = if r.t_s.is_finite() && r.t_s > 0.0 {
            (r.t_s * 1e9).round() as u64
        } else {
            0
        };
        self.start_unix_ns.saturating_add(t)
    }

    fn gain_set(&self, index: u8) -> &str {
        self.gain_sets
            .get(usize::from(index))
            .map_or("unknown", String::as_str)
    }
}

/// Name of a telemetry `fault` code.
pub fn fault_name(code: u8) -> &'static str {
    match code {
        0 => "none",
        1 => "non-finite",
        2 => "joint-range",
        3 => "workspace",
        4 => "following-error",
        5 => "encoder-consistency",
        6 => "kinematics",
        7 => "drive",
        8 => "reference",
        9 => "emergency-stop",
        _ => "unknown",
    }
}

/// Name of a telemetry `law` code (the index in [`LawKind::ALL`]).
pub fn law_name(code: u8) -> &'static str {
    LawKind::ALL
        .get(usize::from(code))
        .map_or("unknown", |l| l.name())
}

/// A JSON number, or `null` when not finite.
struct Num(f64);

impl std::fmt::Display for Num {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_finite() {
            // Display of f64 is the shortest string that reads back to the same value.
            write!(f, "{}", self.0)
        } else {
            f.write_str("null")
        }
    }
}

/// Encodes `r` as the JSON message of `channel` into `out` (cleared first).
/// `telemetry_dropped`: the writer's running count of records the ring dropped.
pub fn encode(
    channel: Channel,
    r: &TelemetryRecord,
    ctx: &RunContext,
    telemetry_dropped: u64,
    out: &mut Vec<u8>,
) {
    out.clear();
    // Writing into a Vec cannot fail.
    let _ = encode_into(channel, r, ctx, telemetry_dropped, out);
}

fn encode_into(
    channel: Channel,
    r: &TelemetryRecord,
    ctx: &RunContext,
    telemetry_dropped: u64,
    out: &mut Vec<u8>,
) -> std::io::Result<()> {
    write!(out, "{{\"t_s\":{},\"cycle\":{}", Num(r.t_s), r.cycle)?;
    match channel {
        Channel::State => {
            let state = RunState::from_u8(r.state);
            write!(
                out,
                ",\"state\":\"{}\",\"state_code\":{},\"fault\":\"{}\",\"fault_code\":{},\"law\":\"{}\",\"gain_set\":\"",
                state.name(),
                r.state,
                fault_name(r.fault),
                r.fault,
                law_name(r.law),
            )?;
            write_json_str_body(out, ctx.gain_set(r.gain_set))?;
            write!(
                out,
                "\",\"source\":\"{}\",\"simulated\":{}",
                ctx.source, ctx.simulated
            )?;
        }
        Channel::Pose => {
            let [x, y, th] = r.pose;
            let [xd, yd, thd] = r.pose_desired;
            let (ex, ey, eth) = (xd - x, yd - y, thd - th);
            write!(
                out,
                ",\"x_m\":{},\"y_m\":{},\"theta_rad\":{},\"xd_m\":{},\"yd_m\":{},\"thetad_rad\":{},\"ex_m\":{},\"ey_m\":{},\"etheta_rad\":{},\"exy_m\":{}",
                Num(x),
                Num(y),
                Num(th),
                Num(xd),
                Num(yd),
                Num(thd),
                Num(ex),
                Num(ey),
                Num(eth),
                Num(ex.hypot(ey)),
            )?;
        }
        Channel::Joints => {
            for (name, values) in [
                ("q", &r.q_rad),
                ("qd", &r.q_desired_rad),
                ("tau", &r.tau_nm),
                ("tau_rise", &r.tau_rise_nm),
                ("tau_ff", &r.tau_ff_nm),
            ] {
                let unit = if name.starts_with('q') { "rad" } else { "nm" };
                for (i, v) in values.iter().enumerate() {
                    write!(out, ",\"{name}{}_{unit}\":{}", i + 1, Num(*v))?;
                }
            }
        }
        Channel::Estimates => {
            write!(
                out,
                ",\"m_tp_hat_kg\":{},\"i_tp_hat_kgm2\":{}",
                Num(r.theta_hat[0]),
                Num(r.theta_hat[1])
            )?;
        }
        Channel::Timing => {
            write!(
                out,
                ",\"wake_latency_us\":{},\"compute_us\":{},\"overruns\":{},\"telemetry_dropped\":{}",
                Num(f64::from(r.wake_latency_us)),
                Num(f64::from(r.compute_us)),
                r.overruns,
                telemetry_dropped
            )?;
        }
    }
    out.push(b'}');
    Ok(())
}

/// The body of a JSON string (quotes and control characters escaped).
fn write_json_str_body(out: &mut Vec<u8>, s: &str) -> std::io::Result<()> {
    for c in s.chars() {
        match c {
            '"' => out.extend_from_slice(b"\\\""),
            '\\' => out.extend_from_slice(b"\\\\"),
            c if (c as u32) < 0x20 => write!(out, "\\u{:04x}", c as u32)?,
            c => {
                let mut b = [0u8; 4];
                out.extend_from_slice(c.encode_utf8(&mut b).as_bytes());
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::telemetry::fixtures;

    fn ctx() -> RunContext {
        fixtures::ctx(&["soft", "pa\"per"], 1_000_000_000)
    }

    fn record() -> TelemetryRecord {
        TelemetryRecord {
            cycle: 7,
            t_s: 0.25,
            q_rad: [0.1, 0.2, 0.3, f64::NAN],
            ..fixtures::record(0)
        }
    }

    #[test]
    fn every_message_is_valid_json_with_the_fields_its_schema_requires() {
        let mut buf = Vec::new();
        for ch in Channel::ALL {
            encode(ch, &record(), &ctx(), 5, &mut buf);
            let msg: serde_json::Value = serde_json::from_slice(&buf)
                .unwrap_or_else(|e| panic!("{ch:?}: {e}: {}", String::from_utf8_lossy(&buf)));
            let schema: serde_json::Value =
                serde_json::from_str(ch.def().schema).expect("schema is JSON");
            let props = schema["properties"].as_object().expect("properties");
            for req in schema["required"].as_array().expect("required") {
                let key = req.as_str().expect("str");
                assert!(
                    props.contains_key(key),
                    "{ch:?}: {key} required but not a property"
                );
                assert!(msg.get(key).is_some(), "{ch:?}: {key} missing in {msg}");
            }
            for key in msg.as_object().expect("object").keys() {
                assert!(props.contains_key(key), "{ch:?}: {key} not in the schema");
            }
        }
    }

    #[test]
    fn values_round_trip_and_non_finite_is_null() {
        let mut buf = Vec::new();
        encode(Channel::Joints, &record(), &ctx(), 0, &mut buf);
        let m: serde_json::Value = serde_json::from_slice(&buf).expect("json");
        assert_eq!(m["q1_rad"], 0.1);
        assert!(m["q4_rad"].is_null());
        assert_eq!(m["tau_ff4_nm"], 1.0);
        encode(Channel::Pose, &record(), &ctx(), 0, &mut buf);
        let m: serde_json::Value = serde_json::from_slice(&buf).expect("json");
        let ex = m["ex_m"].as_f64().expect("ex");
        assert!((ex - 0.001).abs() < 1e-15);
        encode(Channel::State, &record(), &ctx(), 0, &mut buf);
        let m: serde_json::Value = serde_json::from_slice(&buf).expect("json");
        assert_eq!(m["state"], "Running");
        assert_eq!(m["law"], "rise-adaptive");
        assert_eq!(m["gain_set"], "pa\"per");
        encode(Channel::Timing, &record(), &ctx(), 9, &mut buf);
        let m: serde_json::Value = serde_json::from_slice(&buf).expect("json");
        assert_eq!(m["telemetry_dropped"], 9);
        assert_eq!(m["overruns"], 2);
    }

    #[test]
    fn log_time_is_the_start_plus_the_record_time() {
        assert_eq!(ctx().log_time_ns(&record()), 1_250_000_000);
        let r = TelemetryRecord {
            t_s: f64::NAN,
            ..record()
        };
        assert_eq!(ctx().log_time_ns(&r), 1_000_000_000);
    }

    #[test]
    fn law_and_fault_names_cover_their_codes() {
        for (i, l) in LawKind::ALL.iter().enumerate() {
            assert_eq!(law_name(i as u8), l.name());
        }
        for c in 1..=9 {
            assert_ne!(fault_name(c), "unknown");
        }
    }

    /// Every field the shipped layouts plot exists in its channel's schema.
    #[test]
    fn the_shipped_layouts_plot_fields_that_exist() {
        let fields = |topic: &str| -> Vec<String> {
            let def = CHANNELS
                .iter()
                .find(|d| d.topic == topic)
                .unwrap_or_else(|| panic!("the layout names an unknown topic {topic}"));
            let schema: serde_json::Value = serde_json::from_str(def.schema).expect("schema");
            schema["properties"]
                .as_object()
                .expect("properties")
                .keys()
                .cloned()
                .collect()
        };
        let mut checked = 0;
        let foxglove = include_str!("../../../tools/foxglove-layout.json");
        let plotjuggler = include_str!("../../../tools/plotjuggler-layout.xml");
        for (text, sep) in [(foxglove, '.'), (plotjuggler, '/')] {
            for (start, _) in text.match_indices("\"/dualv/") {
                let path: String = text[start + 1..]
                    .chars()
                    .take_while(|c| *c != '"')
                    .collect();
                let rest = &path["/dualv/".len()..];
                let Some((channel, field)) = rest.split_once(sep) else {
                    panic!("{path}: no field");
                };
                let topic = format!("/dualv/{channel}");
                assert!(
                    fields(&topic).iter().any(|f| f == field),
                    "{path}: {field} is not a field of {topic}"
                );
                checked += 1;
            }
        }
        assert!(checked > 20, "only {checked} paths found in the layouts");
    }
}
