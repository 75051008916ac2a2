#!/usr/bin/env python3
"""The live stream against an independent client, during a mock `dualvd run`.

    check_live.py --bin target/release/dualvd [--config config/dual-v.toml] [--duration 4]
                  [--work DIR] [--no-rt]

A copy of the configuration enables [telemetry.live] on a free loopback port with
max_clients = 3 and the default client_backlog (1024). During `dualvd run --drive mock`:
  1. client A (foxglove_ws_client.py, normal) subscribes to everything and records;
  2. client B subscribes and never reads (small receive window);
  3. client C reads for a second, then resets its TCP connection;
  4. a fourth client, with A, B and C connected, must be refused with HTTP 503, and one
     without the subprotocol with HTTP 400.
Then: the run exits 0 without a fault; every channel reached A; each message A got equals
the telemetry.csv row of its cycle (to the CSV's printed digits); ~rate_hz messages per
channel and second; rt-stats.json `live` counts B's drops (B alone), C's end, the refusal,
and A's sent count equals what A received.
"""

import argparse
import csv
import json
import math
import os
import re
import socket
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
CLIENT = os.path.join(HERE, "foxglove_ws_client.py")
REPO = os.path.dirname(os.path.dirname(HERE))

failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what, flush=True)
    if not ok:
        failures.append(what)


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def live_config(src, port, max_clients, backlog, rate_hz):
    text = open(src, encoding="utf-8").read()
    section = (f'[telemetry.live]\nenabled = true\naddress = "127.0.0.1:{port}"\n'
               f"rate_hz = {rate_hz}\nmax_clients = {max_clients}\nclient_backlog = {backlog}\n")
    new, n = re.subn(r"\[telemetry\.live\][^\[]*", section + "\n", text, count=1)
    if n == 0:
        new = text + "\n" + section
    return new


def wait_port(port, proc, timeout=30):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            return False
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return True
        except OSError:
            time.sleep(0.02)
    return False


# The CSV's formatting of each message field: (csv column, decimals).
CSV_FIELDS = {
    "/dualv/pose": {"x_m": ("x_m", 9), "y_m": ("y_m", 9), "theta_rad": ("theta_rad", 9),
                    "xd_m": ("xd_m", 9), "yd_m": ("yd_m", 9), "thetad_rad": ("thetad_rad", 9)},
    "/dualv/joints": dict(
        [(f"q{i}_rad", (f"q{i}_rad", 9)) for i in range(1, 5)]
        + [(f"qd{i}_rad", (f"qd{i}_rad", 9)) for i in range(1, 5)]
        + [(f"tau{i}_nm", (f"tau{i}_nm", 6)) for i in range(1, 5)]),
    "/dualv/estimates": {"m_tp_hat_kg": ("m_tp_hat", 6), "i_tp_hat_kgm2": ("i_tp_hat", 8)},
    "/dualv/timing": {"wake_latency_us": ("wake_latency_us", 2), "compute_us": ("compute_us", 2)},
    "/dualv/state": {},
}


def same(value, text, decimals):
    if value is None:
        return text.lower() in ("nan", "inf", "-inf")
    return abs(float(text) - value) <= 0.5 * 10 ** -decimals * (1 + 1e-9) + 1e-12 * abs(value)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", required=True)
    ap.add_argument("--python", default=sys.executable)
    ap.add_argument("--config", default=os.path.join(REPO, "config", "dual-v.toml"))
    ap.add_argument("--duration", type=float, default=4.0)
    ap.add_argument("--rate-hz", type=float, default=200.0)
    ap.add_argument("--work", default=None)
    ap.add_argument("--no-rt", action="store_true")
    a = ap.parse_args()

    work = a.work or tempfile.mkdtemp(prefix="dualv-interop-live-")
    os.makedirs(work, exist_ok=True)
    port = free_port()
    url = f"ws://127.0.0.1:{port}"
    cfg_path = os.path.join(work, "live.toml")
    with open(cfg_path, "w", encoding="utf-8") as f:
        f.write(live_config(a.config, port, 3, 1024, a.rate_hz))
    out = os.path.join(work, "run")
    cmd = [a.bin, "run", "--drive", "mock", "--config", cfg_path,
           "--duration", str(a.duration), "--out", out]
    if a.no_rt:
        cmd.append("--no-rt")
    print("running:", " ".join(cmd), flush=True)
    run_log = open(os.path.join(work, "run.log"), "w")
    run = subprocess.Popen(cmd, stdout=run_log, stderr=subprocess.STDOUT)
    if not wait_port(port, run):
        run.wait(timeout=30)
        print(open(os.path.join(work, "run.log")).read())
        raise SystemExit("the live stream never listened")

    def client(mode, *extra, out_file=None):
        args = [a.python, CLIENT, "--url", url, "--mode", mode]
        if out_file:
            args += ["--out", out_file]
        return subprocess.Popen(args + list(extra), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)

    jsonl = os.path.join(work, "client-a.jsonl")
    ca = client("normal", "--extra-request",
                json.dumps({"op": "setParameters", "parameters": []}), out_file=jsonl)
    # One after the other, each connected before the next starts.
    end = time.monotonic() + 20
    while time.monotonic() < end and ca.poll() is None:
        if os.path.exists(jsonl) and sum(1 for _ in open(jsonl)) >= 2:
            break
        time.sleep(0.02)
    cb = client("never-read", "--seconds", str(a.duration + 30))
    b_first = cb.stdout.readline()
    cc = client("abrupt", "--seconds", "1.0")
    cc.stdout.readline()
    refused = client("expect-refused")
    r_out, r_err = refused.communicate(timeout=30)
    check(refused.returncode == 0, f"a 4th client is refused with HTTP 503: {r_out.strip()} {r_err.strip()}")
    no_proto = client("expect-400")
    p_out, p_err = no_proto.communicate(timeout=30)
    check(no_proto.returncode == 0, f"a client without the subprotocol gets HTTP 400: {p_out.strip()} {p_err.strip()}")
    c_out, c_err = cc.communicate(timeout=30)
    check(cc.returncode == 0, f"client C read, then reset its connection: {c_out.strip()} {c_err.strip()}")

    code = run.wait(timeout=a.duration + 120)
    run_log.close()
    a_out, a_err = ca.communicate(timeout=30)
    check(ca.returncode == 0, f"client A ended when the server closed: {a_out.strip()} {a_err.strip()[-500:]}")
    cb.kill()
    b_rest, _ = cb.communicate(timeout=10)
    b_out = b_first + b_rest
    check(code == 0, f"dualvd run exited {code} (0 expected; log in {work}/run.log)")

    a_info = json.loads(a_out.strip().splitlines()[-1]) if a_out.strip() else {}
    b_info = json.loads(b_out.strip().splitlines()[0]) if b_out.strip() else {}
    c_info = json.loads(c_out.strip().splitlines()[-1]) if c_out.strip() else {}

    # --- what A received ------------------------------------------------------------------
    lines = [json.loads(l) for l in open(jsonl, encoding="utf-8")]
    info = lines[0].get("serverInfo", {})
    adv = lines[1].get("advertise", {})
    check(info.get("capabilities") == [], "serverInfo: no capabilities (read-only)")
    check(info.get("metadata", {}).get("source") == "run"
          and info.get("metadata", {}).get("simulated") == "true",
          f"serverInfo metadata: {info.get('metadata')}")
    check(bool(info.get("sessionId")), "serverInfo has a sessionId")
    topics = {c["topic"] for c in adv.get("channels", [])}
    check(topics == set(CSV_FIELDS), f"advertise: the five channels ({sorted(topics)})")
    for c in adv.get("channels", []):
        try:
            schema = json.loads(c["schema"])
            ok = c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema" and \
                schema.get("title") == c["schemaName"]
        except (KeyError, ValueError):
            ok = False
        check(ok, f"advertise {c.get('topic')}: json / jsonschema / schema named {c.get('schemaName')}")
    statuses = [l["status"] for l in lines if "status" in l]
    check(any(s.get("level") == 1 and "read-only" in s.get("message", "") for s in statuses),
          f"setParameters answered with a read-only warning: {statuses[:1]}")
    closed = [l["closed"] for l in lines if "closed" in l]
    check(bool(closed) and closed[0].get("code") == 1001,
          f"the server closed with a close frame (1001 going away): {closed}")
    msgs = [l for l in lines if "topic" in l]
    per_topic = {}
    for m in msgs:
        per_topic.setdefault(m["topic"], []).append(m)
    check(set(per_topic) == set(CSV_FIELDS), f"every channel received: { {t: len(v) for t, v in per_topic.items()} }")

    # --- against the CSV ------------------------------------------------------------------
    rows = {}
    with open(os.path.join(out, "telemetry.csv"), encoding="utf-8") as f:
        for row in csv.DictReader(f):
            rows[int(row["cycle"])] = row
    mismatches = []
    for m in msgs:
        msg = m["message"]
        row = rows.get(msg["cycle"])
        if row is None:
            mismatches.append(f"{m['topic']} cycle {msg['cycle']}: no CSV row")
            continue
        if not same(msg["t_s"], row["t_s"], 6):
            mismatches.append(f"{m['topic']} cycle {msg['cycle']}: t_s {msg['t_s']} vs {row['t_s']}")
        for field, (col, dec) in CSV_FIELDS[m["topic"]].items():
            if not same(msg[field], row[col], dec):
                mismatches.append(f"{m['topic']} cycle {msg['cycle']}: {field} {msg[field]} vs {col} {row[col]}")
        if m["topic"] == "/dualv/state":
            if msg["state_code"] != int(row["state"]) or msg["fault_code"] != int(row["fault"]):
                mismatches.append(f"state cycle {msg['cycle']}: {msg['state_code']}/{msg['fault_code']} vs {row['state']}/{row['fault']}")
        if m["topic"] == "/dualv/pose":
            ex = float(row["xd_m"]) - float(row["x_m"])
            if abs(msg["ex_m"] - ex) > 2e-9:
                mismatches.append(f"pose cycle {msg['cycle']}: ex_m {msg['ex_m']} vs {ex}")
    check(not mismatches, f"{len(msgs)} messages equal their CSV rows"
          + (f"; {len(mismatches)} differ, first: {mismatches[:3]}" if mismatches else ""))
    faults = [c for c, r in rows.items() if r["fault"] != "0"]
    check(not faults, f"no fault in telemetry.csv ({len(faults)} rows with one)")
    # Log times: the run's start + t_s.
    lt = [(m["log_time_ns"], m["message"]["t_s"]) for m in per_topic.get("/dualv/timing", [])]
    if len(lt) > 2:
        offs = [ns * 1e-9 - t for ns, t in lt]
        check(max(offs) - min(offs) < 1e-6 and 1.5e9 < offs[0] < 4e9,
              f"log time = start + t_s (offset {offs[0]:.3f} s since 1970)")
    # Rate: messages per channel per second of record time.
    for topic, ms in sorted(per_topic.items()):
        ts = [m["message"]["t_s"] for m in ms]
        span = max(ts) - min(ts)
        rate = (len(ts) - 1) / span if span > 0 else 0
        check(abs(rate - a.rate_hz) <= 0.1 * a.rate_hz,
              f"{topic}: {rate:.1f} messages/s (rate_hz {a.rate_hz})")

    # --- rt-stats.json ----------------------------------------------------------------------
    stats = json.load(open(os.path.join(out, "rt-stats.json"), encoding="utf-8"))
    live = stats.get("live") or {}
    print("rt-stats live:", json.dumps({k: v for k, v in live.items() if k != "clients"}))
    check(live.get("refused", 0) >= 1, f"rt-stats live.refused = {live.get('refused')}")
    check(live.get("rejected", 0) >= 1, f"rt-stats live.rejected = {live.get('rejected')} (no subprotocol)")
    check(live.get("clients_served") == 3 and live.get("max_concurrent") == 3,
          f"3 clients served, 3 at once: {live.get('clients_served')}, {live.get('max_concurrent')}")
    by_addr = {c["address"]: c for c in live.get("clients", [])}
    ca_s, cb_s, cc_s = (by_addr.get(i.get("local")) for i in (a_info, b_info, c_info))
    n_a = len(msgs)
    check(ca_s is not None and ca_s["dropped"] == 0 and ca_s["sent"] == n_a,
          f"client A: sent {ca_s and ca_s['sent']} = received {n_a}, dropped {ca_s and ca_s['dropped']}")
    check(cb_s is not None and cb_s["dropped"] > 0,
          f"client B (never reads): {cb_s and cb_s['dropped']} dropped, counted for it alone")
    check(cc_s is not None and not cc_s["connected"] and cc_s["disconnected_at_s"] < ca_s["disconnected_at_s"] if (cc_s and ca_s) else False,
          f"client C (reset): ended mid-run: {cc_s and cc_s['end']}")
    check(live.get("client_dropped") == sum(c["dropped"] for c in live.get("clients", [])),
          "live.client_dropped is the sum of the clients' drops")
    check(stats.get("overruns", 0) >= 0 and stats.get("exit") == "completed",
          f"run completed: exit {stats.get('exit')}, overruns {stats.get('overruns')}")

    print(f"{'FAILED' if failures else 'passed'}: {len(failures)} failures (work dir {work})")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
