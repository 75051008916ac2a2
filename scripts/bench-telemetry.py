#!/usr/bin/env python3
"""What the live telemetry stream costs the control loop.

    scripts/bench-telemetry.py --bin target/release/dualvd [--duration 20] [--no-rt]
                               [--python .venv-interop/bin/python] [--out bench/telemetry.json]

Three mock runs at the configured rate (10 kHz), `dualvd run --drive mock` in real-time
mode (SCHED_FIFO, locked memory: run as root; --no-rt only to try the script), back to back:
  off       [telemetry.live] disabled;
  on        enabled, no client connected;
  2 clients enabled, two clients (tests/interop/foxglove_ws_client.py, the `websockets`
            package: scripts/interop-venv.sh) subscribed to every channel.
From each run's rt-stats.json: wake-up latency and compute time p50 / p99 / p99.9 / max
(µs), overruns, the stream's counters. Writes bench/telemetry.json and prints a markdown
table for the README. On a 2-core host the clients and the runs share the CPUs: the
numbers are the cost as a user would see it, not the stream's alone.
"""

import argparse
import datetime
import json
import os
import platform
import re
import socket
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLIENT = os.path.join(REPO, "tests", "interop", "foxglove_ws_client.py")


def free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    p = s.getsockname()[1]
    s.close()
    return p


def config_text(src, enabled, port):
    text = open(src, encoding="utf-8").read()
    section = (f"[telemetry.live]\nenabled = {'true' if enabled else 'false'}\n"
               f'address = "127.0.0.1:{port}"\nrate_hz = 200\nmax_clients = 4\nclient_backlog = 1024\n\n')
    new, n = re.subn(r"\[telemetry\.live\][^\[]*", section, text, count=1)
    return new if n else text + "\n" + section


def wait_port(port, proc, timeout=30):
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return True
        except OSError:
            time.sleep(0.02)
    return False


def one_run(a, name, enabled, clients, work):
    port = free_port()
    slug = re.sub(r"[^a-z0-9]+", "-", name)
    cfg = os.path.join(work, f"{slug}.toml")
    with open(cfg, "w", encoding="utf-8") as f:
        f.write(config_text(a.config, enabled, port))
    out = os.path.join(work, slug)
    cmd = [a.bin, "run", "--drive", "mock", "--config", cfg, "--duration", str(a.duration),
           "--out", out]
    if a.no_rt:
        cmd.append("--no-rt")
    print(f"[{name}] {' '.join(cmd)}", flush=True)
    log = open(os.path.join(work, f"{slug}.log"), "w")
    run = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    procs = []
    if clients:
        if not wait_port(port, run):
            raise SystemExit(f"[{name}] the stream never listened (see {work}/{slug}.log)")
        for i in range(clients):
            procs.append(subprocess.Popen(
                [a.python, CLIENT, "--url", f"ws://127.0.0.1:{port}",
                 "--out", os.path.join(work, f"{slug}-client{i}.jsonl")],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    code = run.wait(timeout=a.duration + 120)
    log.close()
    received = []
    for p in procs:
        o, e = p.communicate(timeout=30)
        try:
            received.append(sum(json.loads(o.strip().splitlines()[-1])["counts"].values()))
        except (ValueError, IndexError, KeyError):
            received.append(None)
            print(f"[{name}] client failed: {e.strip()[-300:]}", file=sys.stderr)
    stats = json.load(open(os.path.join(out, "rt-stats.json"), encoding="utf-8"))
    keep = ("p50", "p99", "p999", "max")
    live = stats.get("live")
    r = {
        "name": name,
        "command": " ".join(cmd),
        "exit_code": code,
        "clients": clients,
        "realtime": stats.get("realtime"),
        "priority": stats.get("priority"),
        "memory_locked": stats.get("memory_locked"),
        "cycles": stats.get("cycles"),
        "overruns": stats.get("overruns"),
        "telemetry_dropped": stats.get("telemetry_dropped"),
        "wake_latency_us": {k: stats["wake_latency_us"][k] for k in keep},
        "compute_us": {k: stats["compute_us"][k] for k in keep},
        "peak_rss_kib": stats.get("peak_rss_kib"),
        "live": None if live is None else {k: live[k] for k in (
            "records_streamed", "messages_sent", "client_dropped", "feed_dropped", "clients_served")},
        "client_messages_received": received,
    }
    print(f"[{name}] exit {code}, wake p99.9 {r['wake_latency_us']['p999']} µs, "
          f"compute p99.9 {r['compute_us']['p999']} µs, overruns {r['overruns']}", flush=True)
    return r


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", required=True)
    ap.add_argument("--config", default=os.path.join(REPO, "config", "dual-v.toml"))
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--python", default=None,
                    help="interpreter with `websockets` (default: scripts/interop-venv.sh)")
    ap.add_argument("--out", default=os.path.join(REPO, "bench", "telemetry.json"))
    ap.add_argument("--no-rt", action="store_true")
    a = ap.parse_args()
    if a.python is None:
        a.python = subprocess.check_output([os.path.join(REPO, "scripts", "interop-venv.sh")],
                                           text=True).strip()
    work = tempfile.mkdtemp(prefix="dualv-bench-telemetry-")
    load_before = list(os.getloadavg())
    runs = [one_run(a, "off", False, 0, work),
            one_run(a, "on, no client", True, 0, work),
            one_run(a, "on, 2 clients", True, 2, work)]
    result = {
        "generated": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "host": {"kernel": platform.release(), "machine": platform.machine(),
                 "cpus": os.cpu_count(), "loadavg_before": load_before, "loadavg_after": list(os.getloadavg())},
        "units": "microseconds; wake-up latency = actual wake-up - deadline; compute = wake-up to torque written",
        "duration_s": a.duration,
        "stream": "rate_hz 200, 5 channels (1000 messages/s per client), JSON",
        "runs": runs,
    }
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w", encoding="utf-8") as f:
        json.dump(result, f, indent=2)
        f.write("\n")
    print(f"\nwrote {a.out}\n")
    print("| live stream | wake p50 | wake p99 | wake p99.9 | wake max | compute p50 | compute p99 | compute p99.9 | compute max | overruns | messages sent | dropped |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        w, c, lv = r["wake_latency_us"], r["compute_us"], r["live"] or {}
        print(f"| {r['name']} | {w['p50']:.0f} | {w['p99']:.0f} | {w['p999']:.0f} | {w['max']:.0f} "
              f"| {c['p50']:.1f} | {c['p99']:.1f} | {c['p999']:.1f} | {c['max']:.1f} | {r['overruns']} "
              f"| {lv.get('messages_sent', '–')} | {lv.get('client_dropped', '–')} |")
    return 0 if all(r["exit_code"] == 0 for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
