#!/usr/bin/env python3
"""The reliability campaign: hostile trials against `dualvd`, and the table in
docs/reliability.md that each run regenerates (CI runs it from scripts/test-all.sh).

Every trial runs the release binary on the SIMULATED plant (mock drive, --no-rt) and
checks what a safety-relevant daemon must do whatever happens: no panic (other than the
one injected on purpose), no hang (every trial has a time limit), the right exit status,
zero torque in the last telemetry record, and the fault record kept.

Categories: bad command lines, signals at random times (SIGTERM, SIGINT, SIGHUP,
SIGQUIT, two SIGTERMs, SIGTERM during a SIGSTOP freeze, SIGUSR1), injected faults, a
full disk (a 1 MiB tmpfs, needs root: reported as not run otherwise), a file-size limit,
two runs into one folder, SIGKILL (rows of the crash file whole), stalled handshakes on
the live stream, and the configuration mutation fuzzer (config/tests/fuzz_mutations.rs,
run through cargo with DUALV_CAMPAIGN_OUT) when it exists.

Usage: scripts/reliability-campaign.py [--bin target/release/dualvd] [--seed N]
       [--trials-per-signal N] [--out docs/reliability.md] [--json bench/reliability.json]
       [--config-fuzz-json FILE]
Exit status 0 when every trial passed, 1 otherwise (the table says which).
"""

import argparse
import base64
import csv
import json
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
STATE_STOPPING, STATE_DISABLED, STATE_FAULT = 5, 6, 7
TRIAL_TIMEOUT_S = 60


class Campaign:
    def __init__(self, binary, work):
        self.binary = str(binary)
        self.work = Path(work)
        self.results = {}  # category -> list of (ok, detail)
        self.panics = 0
        self.hangs = 0
        self.lost_fault_records = 0
        self.counter = 0

    def folder(self, tag):
        self.counter += 1
        d = self.work / f"{self.counter:04d}-{tag}"
        return d

    def record(self, category, ok, detail):
        self.results.setdefault(category, []).append((ok, detail))
        mark = "pass" if ok else "FAIL"
        print(f"[{mark}] {category}: {detail}", flush=True)

    def start(self, args, prefix=()):
        return subprocess.Popen(
            [*prefix, self.binary, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
            text=True,
        )

    def finish(self, proc, timeout=TRIAL_TIMEOUT_S):
        try:
            out, err = proc.communicate(timeout=timeout)
            return proc.returncode, out + err, False
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            self.hangs += 1
            return None, out + err, True

    def check_panic(self, text, injected=False):
        if "panicked" in text and not injected:
            self.panics += 1
            return False
        return True


def rows(path):
    with open(path, newline="") as f:
        r = list(csv.reader(f))
    header, body = r[0], r[1:]
    return header, body


def last_row_ok(folder, want_state, name="telemetry.csv"):
    """The last row exists, is whole, has the wanted state and zero torque."""
    path = Path(folder) / name
    if not path.exists():
        return False, f"no {name}"
    header, body = rows(path)
    if not body:
        return False, "no rows"
    last = body[-1]
    if len(last) != len(header):
        return False, "last row not whole"
    state = int(float(last[header.index("state")]))
    torque = [float(last[header.index(f"tau{i}_nm")]) for i in range(1, 5)]
    if state != want_state:
        return False, f"last state {state}, wanted {want_state}"
    if any(t != 0.0 for t in torque):
        return False, f"last torque {torque}"
    return True, "last row zero torque"


def wait_for_handler(pid, signum, limit_s=20):
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("SigCgt:"):
                        if int(line.split()[1], 16) & (1 << (signum - 1)):
                            return True
        except FileNotFoundError:
            return False
        time.sleep(0.0005)
    return False


BAD_COMMAND_LINES = [
    ["run", "--duration", "0"], ["run", "--duration", "-1"], ["run", "--duration", "1e12"],
    ["run", "--duration", "1e-9"], ["run", "--duration", "nan"], ["run", "--duration", "inf"],
    ["run", "--law", "lqr"], ["run", "--gains", "nonexistent"], ["run", "--drive", "ethercat"],
    ["run", "--inject-fault", "meteor@1"], ["run", "--inject-fault", "nan-torque"],
    ["run", "--inject-fault", "nan-torque@-1"], ["run", "--inject-fault", "nan-torque@1e9"],
    ["run", "--inject-fault", "silent@abc"], ["run", "--mock-start-pose", "1,2"],
    ["run", "--mock-start-pose", "a,b,c"], ["run", "--mock-start-pose", "5,5,0"],
    ["run", "--config", "/nonexistent/dual-v.toml"], ["run", "--config", "/dev/null"],
    ["run", "--time-base", "lunar"],
    ["simulate", "--duration", "0"], ["simulate", "--duration", "1e-9"],
    ["simulate", "--telemetry-every", "0"], ["simulate", "--law", "x"],
    ["simulate", "--gains", "missing"], ["simulate", "--scenario", "moon"],
    ["simulate", "--config", "/nonexistent.toml"],
    ["compare", "--jobs", "0"], ["compare", "--jobs", "100000"], ["compare", "--duration", "-5"],
    ["check-config", "/nonexistent.toml"], ["check-config", "/dev/null"],
    ["emulate"], ["emulate", "--iface", "does-not-exist0"],
    ["frobnicate"], ["--version-please"], ["run", "--out"],
]


def bad_command_lines(c):
    for args in BAD_COMMAND_LINES:
        d = c.folder("cli")
        full = list(args)
        if args and args[0] in ("run", "simulate", "compare") and "--out" not in args:
            full += ["--out", str(d)]
        if args and args[0] == "run":
            full.insert(1, "--no-rt")
        proc = c.start(full)
        code, text, hung = c.finish(proc, timeout=30)
        ok = (not hung and code is not None and code != 0
              and c.check_panic(text) and not (d / "telemetry.csv").exists())
        c.record("bad command lines", ok, f"{' '.join(args) or '(none)'} -> exit {code}")


def signal_trial(c, rng, kind):
    d = c.folder(f"sig-{kind}")
    proc = c.start(["run", "--no-rt", "--duration", "4", "--out", str(d)])
    if not wait_for_handler(proc.pid, signal.SIGTERM):
        c.finish(proc)
        c.record("signals", False, f"{kind}: no handler")
        return
    at = rng.uniform(0.0, 3.0)
    time.sleep(at)
    expect_state = STATE_DISABLED
    if kind == "SIGTERM":
        proc.send_signal(signal.SIGTERM)
    elif kind == "SIGINT":
        proc.send_signal(signal.SIGINT)
    elif kind == "SIGHUP":
        proc.send_signal(signal.SIGHUP)
    elif kind == "SIGQUIT":
        proc.send_signal(signal.SIGQUIT)
    elif kind == "SIGUSR1":
        proc.send_signal(signal.SIGUSR1)  # ignored: the run completes
    elif kind == "2xSIGTERM":
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.05)
        proc.send_signal(signal.SIGTERM)
    elif kind == "SIGTERM+freeze":
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.1)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(2.0)
        proc.send_signal(signal.SIGCONT)
    code, text, hung = c.finish(proc)
    ok_last, why = last_row_ok(d, expect_state) if not hung else (False, "hung")
    ok = not hung and code == 0 and c.check_panic(text) and ok_last and (d / "rt-stats.json").exists()
    c.record("signals", ok, f"{kind} at {at:.2f} s -> exit {code}, {why}")


FAULTS = ["drive-fault", "encoder-jump", "nan-torque", "silent", "torque-loss"]


def fault_trial(c, rng, kind):
    d = c.folder(f"fault-{kind}")
    at = rng.uniform(0.3, 2.5)
    proc = c.start(["run", "--no-rt", "--duration", "4", "--inject-fault", f"{kind}@{at:.3f}",
                    "--out", str(d)])
    code, text, hung = c.finish(proc)
    ok_last, why = last_row_ok(d, STATE_FAULT) if not hung else (False, "hung")
    if not ok_last:
        c.lost_fault_records += 1
    ok = not hung and code == 3 and "FAULT at cycle" in text and c.check_panic(text) and ok_last
    c.record("injected faults", ok, f"{kind}@{at:.2f} s -> exit {code}, {why}")


def panic_trial(c, rng):
    d = c.folder("panic")
    at = rng.uniform(0.3, 2.5)
    proc = c.start(["run", "--no-rt", "--duration", "4", "--inject-fault", f"panic@{at:.3f}",
                    "--out", str(d)])
    code, text, hung = c.finish(proc)
    stats = d / "rt-stats.json"
    exit_field = json.loads(stats.read_text()).get("exit") if stats.exists() else None
    ok = (not hung and code == 3 and exit_field == "panicked"
          and (d / "telemetry.incomplete.csv").exists() and not (d / "telemetry.csv").exists())
    c.record("injected faults", ok, f"panic@{at:.2f} s -> exit {code}, rt-stats exit {exit_field}")


def full_disk_trials(c):
    if os.geteuid() != 0:
        c.record("full disk", False, "NOT RUN: mounting a 1 MiB tmpfs needs root")
        return
    # The fault trial keeps running after the disk fills (policy "continue"), so that the
    # fault happens on a full disk; the other one stops at the first error (the default).
    embedded = (REPO / "config" / "dual-v.toml").read_text()
    cont = c.work / "continue.toml"
    cont.write_text(embedded.replace("[realtime]\n", "[realtime]\non_telemetry_error = \"continue\"\n", 1))
    for with_fault in (True, False):
        mnt = Path(tempfile.mkdtemp(prefix="dualv-full-", dir=c.work))
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], check=True)
        try:
            d = mnt / "out"
            args = ["run", "--no-rt", "--duration", "8", "--out", str(d)]
            if with_fault:
                args += ["--config", str(cont), "--inject-fault", "nan-torque@6.5"]
            code, text, hung = c.finish(c.start(args))
            stats_here = (d / "rt-stats.json").exists()
            fallback = "rt-stats written to" in text
            want = 3 if with_fault else 4
            ok = (not hung and code == want and c.check_panic(text) and (stats_here or fallback)
                  and not (d / "telemetry.csv").exists() and not list(d.glob("*.partial"))
                  and not list(d.glob(".*.partial")))
            if with_fault:
                ok = ok and "FAULT at cycle" in text
            c.record("full disk", ok, f"1 MiB tmpfs{' + fault' if with_fault else ''} -> exit {code}"
                     f" (want {want}), stats {'in folder' if stats_here else 'fallback' if fallback else 'MISSING'}")
        finally:
            subprocess.run(["umount", "-l", str(mnt)], check=False)


def file_size_limit_trial(c):
    d = c.folder("fsize")
    code, text, hung = c.finish(c.start(["run", "--no-rt", "--duration", "6", "--out", str(d)],
                                        prefix=("prlimit", "--fsize=40000")))
    ok = not hung and code == 4 and c.check_panic(text) and (d / "telemetry.incomplete.csv").exists()
    c.record("full disk", ok, f"file-size limit 40 kB -> exit {code} (want 4)")


def concurrent_trial(c):
    d = c.folder("two")
    first = c.start(["run", "--no-rt", "--duration", "3", "--out", str(d)])
    t0 = time.monotonic()
    while not (d / ".dualvd.lock").exists() and time.monotonic() - t0 < 20:
        time.sleep(0.01)
    time.sleep(0.2)
    code2, text2, hung2 = c.finish(c.start(["run", "--no-rt", "--duration", "3", "--out", str(d)]))
    code1, text1, hung1 = c.finish(first)
    ok = (not hung1 and not hung2 and code1 == 0 and code2 == 2
          and "another dualvd is writing" in text2 and c.check_panic(text1 + text2))
    c.record("concurrent runs", ok, f"run into a busy folder -> exit {code2}, first exit {code1}")
    d2 = c.folder("two-sim")
    s1 = c.start(["simulate", "--duration", "4", "--out", str(d2)])
    t0 = time.monotonic()
    while not (d2 / ".dualvd.lock").exists() and time.monotonic() - t0 < 20:
        time.sleep(0.01)
    code2, text2, _ = c.finish(c.start(["simulate", "--duration", "4", "--out", str(d2)]))
    code1, _, _ = c.finish(s1)
    ok = code1 == 0 and code2 == 2 and "another dualvd is writing" in text2
    c.record("concurrent runs", ok, f"simulate into a busy folder -> exit {code2}, first exit {code1}")


def sigkill_trial(c, rng):
    d = c.folder("kill")
    proc = c.start(["run", "--no-rt", "--duration", "5", "--out", str(d)])
    time.sleep(rng.uniform(1.5, 3.0))
    proc.kill()
    c.finish(proc)
    partial = d / ".telemetry.csv.partial"
    whole = False
    if partial.exists():
        header, body = rows(partial)
        whole = all(len(r) == len(header) for r in body)
    c.record("SIGKILL", partial.exists() and whole,
             f"crash file {'kept' if partial.exists() else 'MISSING'}, rows {'whole' if whole else 'TRUNCATED'}")


# ---- live stream: hostile handshakes (issue 18, item 7) --------------------------------
# Stalled WebSocket handshakes against the live stream of `simulate --live --paced` (the
# simulated time kept to the wall clock, so the stream lasts as long on a loaded host):
# silent TCP connections and a client that sends one HTTP header line per second must
# neither delay a real viewer nor outlive the handshake deadline (docs/telemetry.md).

LIVE_HANDSHAKE_DEADLINE_S = 2.0  # daemon/src/telemetry/live/handshake.rs
LIVE_SILENT = 3
LIVE_VIEWER_MS = []  # the viewer's time to serverInfo per trial, for the report


def live_free_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def live_config(path, port, max_clients):
    text = (REPO / "config" / "dual-v.toml").read_text()
    section = (f'[telemetry.live]\nenabled = true\naddress = "127.0.0.1:{port}"\n'
               f"rate_hz = 200\nmax_clients = {max_clients}\nclient_backlog = 1024\n\n")
    new, n = re.subn(r"\[telemetry\.live\][^\[]*", section, text, count=1)
    Path(path).write_text(new if n else text + "\n" + section)


def live_wait_listening(port, proc, limit_s=30):
    """Waits for the port without opening a WebSocket-less connection (that would count
    as a failed handshake): /proc/net/tcp lists the listening socket."""
    want = f":{port:04X} "
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s and proc.poll() is None:
        for table in ("/proc/net/tcp", "/proc/net/tcp6"):
            try:
                with open(table) as f:
                    if any(want in line and line.split()[3] == "0A" for line in f):
                        return True
            except OSError:
                pass
        time.sleep(0.02)
    return False


def live_is_open(sock):
    """True while the server has not closed `sock` (nothing to read, no EOF)."""
    timeout = sock.gettimeout()
    try:
        sock.settimeout(0.0)  # a socket with a timeout would wait in recv
        return len(sock.recv(1, socket.MSG_PEEK)) > 0
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        try:
            sock.settimeout(timeout)
        except OSError:
            pass


def live_viewer(port, limit_s):
    """A minimal Foxglove viewer (RFC 6455 by hand): the upgrade, then the first frame.
    Returns (seconds to serverInfo or None, what happened, the socket or None)."""
    t0 = time.monotonic()
    try:
        s = socket.create_connection(("127.0.0.1", port), timeout=limit_s)
        key = base64.b64encode(os.urandom(16)).decode()
        s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                   f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                   "Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n").encode())
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = s.recv(4096)
            if not chunk:
                return None, "closed during the handshake", None
            buf += chunk
        head, rest = buf.split(b"\r\n\r\n", 1)
        if not head.startswith(b"HTTP/1.1 101"):
            return None, head.split(b"\r\n")[0].decode(errors="replace"), None

        def need(n):
            nonlocal rest
            while len(rest) < n:
                chunk = s.recv(65536)
                if not chunk:
                    raise ConnectionError("closed before serverInfo")
                rest += chunk
            out, rest = rest[:n], rest[n:]
            return out

        b0, b1 = need(2)
        n = b1 & 0x7F
        if n == 126:
            n = int.from_bytes(need(2), "big")
        elif n == 127:
            n = int.from_bytes(need(8), "big")
        msg = json.loads(need(n)) if b0 & 0x0F == 1 else {}
        if msg.get("op") != "serverInfo":
            return None, f"first message {msg.get('op')!r}", None
        return time.monotonic() - t0, "serverInfo", s
    except (OSError, ValueError) as e:
        return None, f"{type(e).__name__}: {e}", None


def live_trickler(port, proc, stop, out):
    """One HTTP header line per second, never the blank line that ends the request."""
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    out["sock"] = s
    out["t0"] = time.monotonic()
    lines = [b"GET / HTTP/1.1\r\n"] + [f"X-Slow-{k}: {k}\r\n".encode() for k in range(60)]
    try:
        for line in lines:
            if stop.is_set():
                break
            s.sendall(line)
            out["sent"] = out.get("sent", 0) + 1
            if stop.wait(1.0):
                break
            if not live_is_open(s):
                break
    except OSError:
        pass
    if not live_is_open(s):
        out["closed_after_s"] = time.monotonic() - out["t0"]
        out["closed_while_running"] = proc.poll() is None


def live_stalled_handshakes_trial(c, trickle):
    """3 silent connections (and, with `trickle`, one header line per second), then a
    viewer: it gets serverInfo while every stalled one is still open, each stalled one is
    closed by the server while the simulation still goes on, and the log says so, one line
    each, as it says where to connect and the viewer's connect."""
    what = f"{LIVE_SILENT} silent" + (" + 1 header/s" if trickle else "")
    d = c.folder("live-stalled")
    d.mkdir(parents=True, exist_ok=True)
    port = live_free_port()
    cfg = d / "live.toml"
    live_config(cfg, port, max_clients=2)
    proc = c.start(["simulate", "--live", "--paced", "--duration", "8", "--config", str(cfg),
                    "--out", str(d / "sim")])
    silent, stop, trick, viewer, took = [], threading.Event(), {}, None, None
    try:
        if not live_wait_listening(port, proc):
            c.finish(proc)
            c.record("live stream", False, f"{what}: the stream never listened")
            return
        silent = [socket.create_connection(("127.0.0.1", port), timeout=5) for _ in range(LIVE_SILENT)]
        silent_t0 = time.monotonic()
        th = threading.Thread(target=live_trickler, args=(port, proc, stop, trick), daemon=True)
        if trickle:
            th.start()
        time.sleep(0.3)  # the stalled ones are in (and the trickler has sent a line)
        took, how, viewer = live_viewer(port, limit_s=15)
        stalled = list(silent) + ([trick["sock"]] if trick.get("sock") else [])
        stalled_open = sum(live_is_open(s) for s in stalled)
        # Every stalled one is dropped at its deadline (hang guard: 15 s).
        t_guard = time.monotonic() + 15
        while time.monotonic() < t_guard and any(live_is_open(s) for s in silent):
            time.sleep(0.02)
        silent_closed_s = None if any(live_is_open(s) for s in silent) else time.monotonic() - silent_t0
        silent_closed_while_running = proc.poll() is None
        if trickle:
            th.join(timeout=15)
        if viewer:
            viewer.close()
        code, text, hung = c.finish(proc)
        timed_out = text.count("handshake not finished within")
        said_where = f"ws://127.0.0.1:{port}" in text
        viewer_logged = text.count(" connected (1 now)")
        n_stalled = LIVE_SILENT + (1 if trickle else 0)
        trickler_ok = not trickle or (trick.get("closed_after_s") is not None
                                      and trick.get("closed_while_running", False))
        ok = (took is not None and stalled_open == n_stalled
              and silent_closed_s is not None and silent_closed_while_running and trickler_ok
              and silent_closed_s >= LIVE_HANDSHAKE_DEADLINE_S - 0.05  # not before it
              and not hung and code == 0 and c.check_panic(text)
              and said_where and viewer_logged == 1 and timed_out == n_stalled)
        ms = f"{took * 1000:.0f} ms" if took is not None else f"NONE ({how})"
        closed = "never" if silent_closed_s is None else f"{silent_closed_s:.2f} s"
        detail = (f"{what}: viewer serverInfo in {ms} with {stalled_open} of {n_stalled} stalled still"
                  f" open; silent ones closed by {closed}")
        if trickle:
            t = trick.get("closed_after_s")
            detail += (f", trickler at {'never' if t is None else f'{t:.2f} s'} after"
                       f" {trick.get('sent', 0)} lines")
        detail += (f"; logged: the address {'yes' if said_where else 'NO'}, {viewer_logged} connect,"
                   f" {timed_out} handshakes past the deadline; exit {code}")
    except OSError as e:
        ok, detail = False, f"{what}: {type(e).__name__}: {e}"
    finally:
        stop.set()
        for s in silent:
            s.close()
        if trick.get("sock"):
            trick["sock"].close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    LIVE_VIEWER_MS.append((what, None if took is None else round(took * 1000, 1)))
    c.record("live stream", ok, detail)


def live_stream_trials(c, trials=2):
    for _ in range(trials):
        live_stalled_handshakes_trial(c, trickle=False)
        live_stalled_handshakes_trial(c, trickle=True)
# ---- end of live stream block -----------------------------------------------------------

def config_fuzz(c, summary_path=None):
    if summary_path:
        # The summary the fuzzer left during the test command's `cargo test --workspace`.
        p = Path(summary_path)
        if not p.exists():
            c.record("configuration mutations", False, f"no fuzzer summary at {p}")
            return None
        summary = json.loads(p.read_text())
        c.record("configuration mutations", summary.get("panics", 1) == 0,
                 f"{summary.get('trials')} mutated files, {summary.get('panics')} panics")
        return summary
    test = REPO / "config" / "tests" / "fuzz_mutations.rs"
    if not test.exists():
        c.record("configuration mutations", False, "NOT RUN: config/tests/fuzz_mutations.rs is missing")
        return None
    out = c.work / "config-fuzz.json"
    env = dict(os.environ, DUALV_CAMPAIGN_OUT=str(out))
    r = subprocess.run(["cargo", "test", "--locked", "-q", "-p", "dualv-config", "--test", "fuzz_mutations"],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=1800)
    if r.returncode != 0 or not out.exists():
        c.record("configuration mutations", False, f"fuzzer failed (exit {r.returncode})")
        sys.stdout.write(r.stdout[-4000:] + r.stderr[-4000:])
        return None
    summary = json.loads(out.read_text())
    ok = summary.get("panics", 1) == 0
    c.record("configuration mutations", ok,
             f"{summary.get('trials')} mutated files, {summary.get('panics')} panics")
    return summary


def write_report(c, args, fuzz, elapsed_s):
    categories = list(c.results.items())
    total = sum(len(v) for _, v in categories) - (1 if fuzz else 0) + (fuzz or {}).get("trials", 0)
    lines = [
        "# Reliability campaign",
        "",
        "Regenerated by `scripts/reliability-campaign.py` on every run of the test command",
        "(`scripts/test-all.sh`, so on every CI run); compare a new campaign against this one.",
        "All trials run the release `dualvd` on the **simulated** plant (mock drive, `--no-rt`).",
        "",
        f"Seed {args.seed}, {total} trials, {elapsed_s:.0f} s.",
        "",
        "| category | trials | passed | failed |",
        "|---|---|---|---|",
    ]
    for name, res in categories:
        n = len(res)
        if name == "configuration mutations" and fuzz:
            n = fuzz.get("trials", n)
            passed = n if res[0][0] else 0
        else:
            passed = sum(1 for ok, _ in res if ok)
        lines.append(f"| {name} | {n} | {passed} | {n - passed} |")
    lines += [
        "",
        f"- panics (other than the injected one): **{c.panics}**",
        f"- hangs (a trial over its {TRIAL_TIMEOUT_S} s limit): **{c.hangs}**",
        f"- fault trials whose last telemetry row was not the fault with zero torque: **{c.lost_fault_records}**",
        "",
    ]
    if LIVE_VIEWER_MS:
        lines += ["Live stream, the viewer's time to `serverInfo` with the stalled handshakes open: "
                  + ", ".join(f"{w}: {'NONE' if ms is None else f'{ms:.0f} ms'}" for w, ms in LIVE_VIEWER_MS)
                  + ".", ""]
    if fuzz and fuzz.get("by_kind"):
        lines += ["Configuration mutations by kind:", "", "| mutation | trials | accepted | refused | panics |",
                  "|---|---|---|---|---|"]
        for kind, v in sorted(fuzz["by_kind"].items()):
            lines.append(f"| {kind} | {v.get('trials')} | {v.get('accepted')} | {v.get('refused')} | {v.get('panics')} |")
        lines.append("")
    lines += ["What each category checks:", "",
              "- *bad command lines*: exit ≠ 0 with a message, no panic, no telemetry file.",
              "- *signals*: a controlled stop at a random time (SIGTERM, SIGINT, SIGHUP, SIGQUIT; two SIGTERMs"
              " = immediate stop; SIGTERM then a 2 s SIGSTOP freeze; SIGUSR1 ignored) exits 0 with rt-stats"
              " and a last row `Disabled` at zero torque.",
              "- *injected faults*: exit 3, the `FAULT at` line, the last row the fault at zero torque; an injected"
              " panic exits 3 with `telemetry.incomplete.csv` and rt-stats `exit: panicked`.",
              "- *full disk*: a 1 MiB tmpfs (and a 40 kB file-size limit): exit 3 with the fault, else 4; rt-stats in"
              " the folder or the fallback place; no `telemetry.csv`, no `.partial` left.",
              "- *concurrent runs*: a second `run`/`simulate` into a busy folder exits 2 and changes nothing.",
              "- *SIGKILL*: the crash file `.telemetry.csv.partial` is kept with whole rows only.",
              "- *live stream*: during `simulate --live --paced`, 3 TCP connections that send nothing"
              " (and, every other trial, one that sends an HTTP header line per second): a WebSocket"
              " viewer gets `serverInfo` while every stalled one is still open, the server closes each"
              " stalled one (2 s handshake deadline) while the simulation goes on, the log has the"
              " `ws://` address, the viewer's connect and one line per stalled handshake, exit 0.",
              "- *configuration mutations*: `config/tests/fuzz_mutations.rs`, no panic, every error named.", ""]
    failures = [(n, d) for n, res in categories for ok, d in res if not ok]
    if failures:
        lines += ["Failed trials:", ""] + [f"- {n}: {d}" for n, d in failures] + [""]
    Path(args.out).write_text("\n".join(lines))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({
        "seed": args.seed, "trials": total, "panics": c.panics, "hangs": c.hangs,
        "lost_fault_records": c.lost_fault_records, "seconds": round(elapsed_s, 1),
        "categories": {n: {"trials": len(r), "passed": sum(1 for ok, _ in r if ok)} for n, r in categories},
        "config_mutations": fuzz,
    }, indent=2))
    return not failures and c.panics == 0 and c.hangs == 0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=str(REPO / "target" / "release" / "dualvd"))
    ap.add_argument("--seed", type=int, default=int(time.time()) % 100000)
    ap.add_argument("--trials-per-signal", type=int, default=2)
    ap.add_argument("--out", default=str(REPO / "docs" / "reliability.md"))
    ap.add_argument("--json", default=str(REPO / "bench" / "reliability.json"))
    ap.add_argument("--config-fuzz-json", default=None,
                    help="the summary config/tests/fuzz_mutations.rs wrote (DUALV_CAMPAIGN_OUT); "
                         "without it the fuzzer is run here through cargo")
    args = ap.parse_args()
    if not os.access(args.bin, os.X_OK):
        sys.exit(f"reliability-campaign: {args.bin} is not an executable (cargo build --release -p dualvd)")
    rng = random.Random(args.seed)
    work = tempfile.mkdtemp(prefix="dualv-campaign-")
    c = Campaign(args.bin, work)
    t0 = time.monotonic()
    try:
        bad_command_lines(c)
        for kind in ["SIGTERM", "SIGINT", "SIGHUP", "SIGQUIT", "2xSIGTERM", "SIGTERM+freeze", "SIGUSR1"]:
            for _ in range(args.trials_per_signal if kind != "SIGUSR1" else 1):
                signal_trial(c, rng, kind)
        for kind in FAULTS:
            for _ in range(2):
                fault_trial(c, rng, kind)
        panic_trial(c, rng)
        full_disk_trials(c)
        file_size_limit_trial(c)
        concurrent_trial(c)
        sigkill_trial(c, rng)
        live_stream_trials(c)
        fuzz = config_fuzz(c, args.config_fuzz_json)
        ok = write_report(c, args, fuzz, time.monotonic() - t0)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"reliability-campaign: wrote {args.out} and {args.json}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
