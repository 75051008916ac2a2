#!/usr/bin/env python3
"""Third-party check of a dualvd MCAP recording: read with the MCAP project's Python reader
(PyPI `mcap`, zstd chunks through `zstandard`), every message validated with `jsonschema`
against the JSON schema its own channel embeds, and, given the CSV of the same run, every
value compared with the CSV within the CSV's formatting. None of dualvd's code is used.

    check_mcap.py FILE.mcap [--csv telemetry.csv] [--source run|serve|simulate|csv-export]
                            [--allow-uncompressed]

Exit status 0 when every check passes, 1 otherwise (each failure printed), 2 for usage.
"""

import argparse
import csv
import json
import math
import sys

from jsonschema import Draft202012Validator
from mcap.reader import make_reader

TOPICS = ["/dualv/state", "/dualv/pose", "/dualv/joints", "/dualv/estimates", "/dualv/timing"]

# CSV column -> (topic, field, tolerance). The tolerances are the CSV's formatting:
# positions and angles {:.9}, torques {:.6}, m_tp_hat {:.6}, i_tp_hat {:.8}, t_s {:.6},
# the latencies {:.2}; a printed value is within half a unit of its last digit.
COLUMNS = {"t_s": ("/dualv/pose", "t_s", 1e-6)}
for c in ["x_m", "y_m", "theta_rad", "xd_m", "yd_m", "thetad_rad"]:
    COLUMNS[c] = ("/dualv/pose", c, 1e-9)
for i in range(1, 5):
    COLUMNS[f"q{i}_rad"] = ("/dualv/joints", f"q{i}_rad", 1e-9)
    COLUMNS[f"qd{i}_rad"] = ("/dualv/joints", f"qd{i}_rad", 1e-9)
    COLUMNS[f"tau{i}_nm"] = ("/dualv/joints", f"tau{i}_nm", 1e-6)
COLUMNS["m_tp_hat"] = ("/dualv/estimates", "m_tp_hat_kg", 1e-6)
COLUMNS["i_tp_hat"] = ("/dualv/estimates", "i_tp_hat_kgm2", 1e-8)
COLUMNS["state"] = ("/dualv/state", "state_code", 0)
COLUMNS["fault"] = ("/dualv/state", "fault_code", 0)
COLUMNS["wake_latency_us"] = ("/dualv/timing", "wake_latency_us", 0.01)
COLUMNS["compute_us"] = ("/dualv/timing", "compute_us", 0.01)


class Checker:
    def __init__(self, name):
        self.name = name
        self.failures = []

    def fail(self, what):
        if len(self.failures) < 50:
            print(f"FAIL {self.name}: {what}", file=sys.stderr)
        self.failures.append(what)

    def expect(self, cond, what):
        if not cond:
            self.fail(what)
        return cond


def close(a, b, tol):
    if a is None or b is None:
        # null in JSON is a non-finite value; the CSV prints NaN/inf.
        x = b if a is None else a
        return (a is None and b is None) or (isinstance(x, float) and not math.isfinite(x))
    if tol == 0:
        return a == b
    # The CSV rounds to the tolerance's digits: allow half a unit plus float noise.
    return abs(a - b) <= tol * 0.5 + 1e-12 * max(1.0, abs(a))


def main():
    try:
        return check()
    except Exception as e:  # noqa: BLE001 - a reader that gives up is the finding
        print(f"FAIL {sys.argv[-1] if len(sys.argv) > 1 else '?'}: not a readable MCAP file: {type(e).__name__}: {e}", file=sys.stderr)
        print("check_mcap: FAILED (the MCAP reader could not read the file)")
        return 1


def check():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mcap")
    ap.add_argument("--csv", help="the telemetry.csv of the same run")
    ap.add_argument("--source", help="the source every state message must name")
    ap.add_argument("--allow-uncompressed", action="store_true")
    args = ap.parse_args()
    ck = Checker(args.mcap)

    with open(args.mcap, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if not ck.expect(summary is not None, "no summary section (the file is not indexed)"):
            return report(ck, {})
        stats = summary.statistics
        ck.expect(stats is not None, "no statistics record")
        ck.expect(len(summary.chunk_indexes) > 0, "no chunk indexes")
        for ci in summary.chunk_indexes:
            if not args.allow_uncompressed:
                ck.expect(ci.compression == "zstd", f"chunk at {ci.chunk_start_offset}: compression {ci.compression!r}, not zstd")
            if ci.message_end_time or ci.message_start_time:
                ck.expect(len(ci.message_index_offsets) > 0, f"chunk at {ci.chunk_start_offset}: no message indexes")
        by_topic = {c.topic: c for c in summary.channels.values()}
        validators = {}
        for topic in TOPICS:
            ch = by_topic.get(topic)
            if not ck.expect(ch is not None, f"no channel {topic}"):
                continue
            ck.expect(ch.message_encoding == "json", f"{topic}: message encoding {ch.message_encoding!r}")
            schema = summary.schemas.get(ch.schema_id)
            if not ck.expect(schema is not None, f"{topic}: no schema"):
                continue
            ck.expect(schema.encoding == "jsonschema", f"{topic}: schema encoding {schema.encoding!r}")
            try:
                js = json.loads(schema.data)
                Draft202012Validator.check_schema(js)
                validators[topic] = Draft202012Validator(js)
            except Exception as e:  # noqa: BLE001 - any failure is the finding
                ck.fail(f"{topic}: schema {schema.name} is not a valid JSON schema: {e}")
        metadata = [m for m in reader.iter_metadata() if m.name == "dualv"]
        if ck.expect(len(metadata) == 1, f"{len(metadata)} 'dualv' metadata records, want 1"):
            md = metadata[0].metadata
            for key in ["dualvd_version", "source", "simulated", "law", "gains"]:
                ck.expect(key in md, f"metadata lacks {key!r}")

        counts = {t: 0 for t in TOPICS}
        msgs = {t: [] for t in TOPICS}
        last_time = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            t = channel.topic
            if t not in counts:
                continue
            counts[t] += 1
            try:
                m = json.loads(message.data)
            except ValueError as e:
                ck.fail(f"{t} message {counts[t]}: not JSON: {e}")
                continue
            v = validators.get(t)
            if v is not None:
                errs = list(v.iter_errors(m))
                if errs:
                    ck.fail(f"{t} message {counts[t]} does not validate: {errs[0].message}")
            ck.expect(message.log_time == message.publish_time, f"{t}: log_time != publish_time")
            ck.expect(message.sequence == m.get("cycle", -1) & 0xFFFFFFFF, f"{t}: sequence {message.sequence} != cycle {m.get('cycle')}")
            ck.expect(message.log_time >= last_time.get(t, 0), f"{t}: log time goes back at cycle {m.get('cycle')}")
            last_time[t] = message.log_time
            if args.source is not None and t == "/dualv/state":
                ck.expect(m.get("source") == args.source, f"source {m.get('source')!r}, want {args.source!r}")
            msgs[t].append((m, message.log_time))
        if stats is not None:
            for cid, n in stats.channel_message_counts.items():
                topic = summary.channels[cid].topic
                ck.expect(n == counts.get(topic), f"{topic}: statistics say {n} messages, the file has {counts.get(topic)}")
        for t in TOPICS:
            ck.expect(counts[t] > 0, f"{t}: no messages")
        if len(set(counts.values())) != 1:
            ck.fail(f"channels differ in message count: {counts}")
        # One record = one message per channel with the same cycle and time.
        n = min(counts.values())
        for i in range(n):
            cyc = {msgs[t][i][0].get("cycle") for t in TOPICS}
            lt = {msgs[t][i][1] for t in TOPICS}
            if not ck.expect(len(cyc) == 1 and len(lt) == 1, f"record {i}: channels disagree on cycle {cyc} / log time {lt}"):
                break

    if args.csv:
        compare_csv(ck, args.csv, msgs)
    return report(ck, counts)


def compare_csv(ck, path, msgs):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for t in TOPICS:
        ck.expect(len(msgs[t]) == len(rows), f"{t}: {len(msgs[t])} messages, {path} has {len(rows)} rows")
    n = min(len(rows), *(len(msgs[t]) for t in TOPICS))
    realtime = rows and "cycle" in rows[0]
    t0_log = msgs["/dualv/pose"][0][1] if n else 0
    t0 = float(rows[0]["t_s"]) if n else 0.0
    bad = 0
    for i in range(n):
        row = rows[i]
        if realtime:
            ok = ck.expect(int(row["cycle"]) == msgs["/dualv/state"][i][0]["cycle"], f"row {i + 2}: cycle {row['cycle']} vs {msgs['/dualv/state'][i][0]['cycle']}")
            if not ok:
                return
        for col, (topic, field, tol) in COLUMNS.items():
            if col not in row:
                continue
            a = float(row[col])
            b = msgs[topic][i][0].get(field)
            if not close(b, a, tol):
                bad += 1
                if bad <= 10:
                    ck.fail(f"row {i + 2} {col}: CSV {row[col]} vs {topic}.{field} {b} (tolerance {tol})")
        # Message times follow t_s (to the microsecond the CSV prints).
        dt_csv = float(row["t_s"]) - t0
        dt_log = (msgs["/dualv/pose"][i][1] - t0_log) * 1e-9
        if abs(dt_csv - dt_log) > 2e-6 and bad <= 10:
            bad += 1
            ck.fail(f"row {i + 2}: log time {dt_log:.9f} s after the first, t_s says {dt_csv:.6f} s")
    if bad > 10:
        ck.fail(f"{bad} values differ from the CSV in all")
    ck.csv_rows = len(rows)


def report(ck, counts):
    if ck.failures:
        print(f"check_mcap: {ck.name}: FAILED ({len(ck.failures)} problems)")
        return 1
    n = next(iter(counts.values()), 0)
    extra = f", values equal to {getattr(ck, 'csv_rows', 0)} CSV rows" if hasattr(ck, "csv_rows") else ""
    print(f"check_mcap: {ck.name}: OK: {len(counts)} channels x {n} messages, schemas valid, every message validated{extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
