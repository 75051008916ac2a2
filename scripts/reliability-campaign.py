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
two runs into one folder, SIGKILL (rows of the crash file whole), `serve`'s control
socket under hostile clients (estop under 80 slow/idle connections and a long
validation, deadlines, hang-ups, special files, strict protocol), face targets and
`recover` on `serve` (a validated target never faults; the way back into the box), stalled handshakes on the live stream, `serve`'s evidence (a full state disk, SIGKILL mid-trajectory and the restart, `report` over broken folders), and the configuration
mutation fuzzer (config/tests/fuzz_mutations.rs, run through cargo with
DUALV_CAMPAIGN_OUT) when it exists.

Usage: scripts/reliability-campaign.py [--bin target/release/dualvd] [--seed N]
       [--trials-per-signal N] [--out docs/reliability.md] [--json bench/reliability.json]
       [--config-fuzz-json FILE] [--only serve-evidence]
--only serve-evidence runs just the serve evidence trials (a quick check; its table is
partial, so give it its own --out/--json).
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
        self.notes = []  # measured lines printed under the table
        self.measured = []  # lines of measured numbers for the report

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

# ---------------------------------------------------------------------------------------
# Evidence trials of `serve` (issue 18, items 4-5): a full state disk during an
# experiment, SIGKILL mid-trajectory then a restart, `report` over broken folders.
# Each records its measured numbers in c.measured (printed under the table).

def serve_start(c, folder, state):
    sock = folder / "control.sock"
    proc = c.start(["serve", "--no-rt", "--socket", str(sock), "--state-dir", str(state)])
    t0 = time.monotonic()
    while time.monotonic() - t0 < 60:
        if serve_status(sock) is not None:
            return proc, sock
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    return proc, None


def serve_call(sock, cmd, **fields):
    import socket as so
    try:
        s = so.socket(so.AF_UNIX, so.SOCK_STREAM)
        s.settimeout(30)
        s.connect(str(sock))
        f = s.makefile("rwb")
        f.write(json.dumps({"v": 1, "cmd": cmd, **fields}).encode() + b"\n")
        f.flush()
        line = f.readline()
        s.close()
        return json.loads(line) if line else None
    except (OSError, ValueError):
        return None


def serve_status(sock):
    r = serve_call(sock, "status")
    return r.get("status") if r else None


def serve_wait(sock, pred, limit_s=120):
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        s = serve_status(sock)
        if s is not None and pred(s):
            return s
        time.sleep(0.02)
    return None


def rss_kib(pid):
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def csv_tail(path):
    """(rows, t_s of the last whole row) of a telemetry CSV."""
    text = Path(path).read_text() if Path(path).exists() else ""
    whole = text[: text.rfind("\n")] if "\n" in text else ""
    lines = whole.split("\n")[1:] if whole else []
    last_t = float(lines[-1].split(",")[1]) if lines else float("nan")
    return len(lines), last_t


def serve_full_disk_trial(c):
    cat = "serve: full state disk"
    if os.geteuid() != 0:
        c.record(cat, False, "NOT RUN: mounting a 20 MB tmpfs needs root")
        return
    d = c.folder("serve-full")
    d.mkdir(parents=True)
    state = d / "state"
    state.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=20m", "tmpfs", str(state)], check=True)
    proc = None
    try:
        proc, sock = serve_start(c, d, state)
        if sock is None:
            c.record(cat, False, "serve did not start")
            return
        serve_call(sock, "enable")
        # The default 45 s run does not fit in 20 MB: refused before anything moves.
        r = serve_call(sock, "run")
        refused = r is not None and not r.get("ok") and "not enough free space" in r.get("message", "")
        state_after = (serve_status(sock) or {}).get("state")
        c.record(cat, refused and state_after == "holding",
                 f"45 s run on a 20 MB disk refused up front: {'yes' if refused else 'NO'}"
                 f" ({(r or {}).get('message', '')[:90]}…), state {state_after}")
        # A run that fits; something else fills the disk 2 s into it.
        r = serve_call(sock, "run", cycles=1)
        folder = Path(r["path"]) if r and r.get("ok") else None
        serve_wait(sock, lambda s: (s.get("experiment") or {}).get("elapsed_s", 0) >= 2.0)
        rss_before = rss_kib(proc.pid)
        with open(state / "filler", "wb") as f:
            try:
                while True:
                    f.write(b"\0" * (1 << 16))
            except OSError:
                pass
        s = serve_wait(sock, lambda s: s.get("experiment") is None
                       and ((s.get("recording") or {}).get("last_experiment") or {}).get("name"))
        last = ((s or {}).get("recording") or {}).get("last_experiment") or {}
        # 20 s idle on the full disk (the rolling log failing), RSS sampled.
        samples = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 20:
            samples.append(rss_kib(proc.pid) or 0)
            time.sleep(1.0)
        runs = (serve_call(sock, "runs") or {}).get("runs", [])
        proc.send_signal(signal.SIGTERM)
        code, text, hung = c.finish(proc)
        proc = None
        m = json.loads((folder / "metrics.json").read_text()) if folder and (folder / "metrics.json").exists() else {}
        csvm = (m.get("recording") or {}).get("telemetry_csv") or {}
        rows, _ = csv_tail(folder / "telemetry.incomplete.csv") if folder else (0, 0)
        ok = (m.get("outcome") == "recording-failed" and last.get("outcome") == "recording-failed"
              and any(x.get("outcome") == "recording-failed" for x in runs)
              and folder is not None and (folder / "telemetry.incomplete.csv").exists()
              and not (folder / "telemetry.csv").exists() and csvm.get("rows_written") == rows)
        c.record(cat, ok, f"disk filled mid-run: outcome {m.get('outcome')}, telemetry.incomplete.csv {rows} rows"
                 f" (metrics: {csvm.get('rows_written')} written, {csvm.get('rows_lost')} lost), runs and status agree")
        err_lines = text.count("\n")
        space_lines = text.count("No space left")
        stats = (state / "rt-stats.json").exists()
        ok = not hung and code == 4 and stats and space_lines <= 8 and c.check_panic(text)
        c.record(cat, ok, f"SIGTERM after it -> exit {code} (want 4), rt-stats.json {'in the state folder' if stats else 'MISSING'},"
                 f" {space_lines} log lines name the full disk ({err_lines} lines in all)")
        growth = (samples[-1] - samples[0]) if len(samples) > 1 else 0
        ok = len(samples) > 1 and growth < 1024
        c.record(cat, ok, f"RSS over 20 s idle on the full disk: {samples[0] if samples else '?'} -> "
                 f"{samples[-1] if samples else '?'} kB ({growth:+d} kB)")
        c.measured.append(f"serve, full state disk: RSS {rss_before} kB before the disk filled, "
                          f"{samples[0] if samples else '?'} → {samples[-1] if samples else '?'} kB over 20 s idle on it "
                          f"({growth:+d} kB); {space_lines} log lines named the full disk, {err_lines} lines on stderr in all; "
                          f"exit {code}")
    finally:
        if proc is not None:
            proc.kill()
            c.finish(proc)
        subprocess.run(["umount", "-l", str(state)], check=False)


def serve_sigkill_trials(c, rng, n=5):
    cat = "serve: SIGKILL mid-trajectory"
    losses = []
    for k in range(n):
        d = c.folder("serve-kill")
        d.mkdir(parents=True)
        state = d / "state"
        proc, sock = serve_start(c, d, state)
        if sock is None:
            c.record(cat, False, "serve did not start")
            c.finish(proc)
            continue
        serve_call(sock, "enable")
        r = serve_call(sock, "run", cycles=1)
        folder = Path(r["path"]) if r and r.get("ok") else None
        at = rng.uniform(1.0, 5.0)
        serve_wait(sock, lambda s: (s.get("experiment") or {}).get("elapsed_s", 0) >= at)
        before = serve_status(sock) or {}
        t_asked = time.monotonic()
        proc.kill()
        t_kill = before.get("t_s", float("nan")) + (time.monotonic() - t_asked)
        c.finish(proc)
        partial = folder / ".telemetry.csv.partial" if folder else Path("/nonexistent")
        rows, last_t = csv_tail(partial)
        lost = t_kill - last_t
        losses.append(lost)
        proc2, sock2 = serve_start(c, d, state)
        m = json.loads((folder / "metrics.json").read_text()) if folder and (folder / "metrics.json").exists() else {}
        kept = ((m.get("recording") or {}).get("telemetry_csv") or {}).get("file") or ""
        last = ((serve_status(sock2) or {}).get("recording") or {}).get("last_experiment") or {} if sock2 else {}
        if proc2.poll() is None:
            proc2.send_signal(signal.SIGTERM)
        code2, text2, _ = c.finish(proc2)
        ok = (lost <= 0.15 and m.get("outcome") == "interrupted" and kept.startswith("telemetry.interrupted-")
              and (folder / kept).exists() and last.get("outcome") == "interrupted" and code2 == 0)
        c.record(cat, ok, f"killed {at:.2f} s in: {rows} rows kept, {lost * 1000:.0f} ms lost (bound 150 ms);"
                 f" restart -> {m.get('outcome')}, {kept or 'no file'}, restart exit {code2}")
    if losses:
        c.measured.append(f"serve, SIGKILL mid-trajectory ({len(losses)} trials): telemetry lost "
                          f"{', '.join(f'{x * 1000:.0f}' for x in losses)} ms (max {max(losses) * 1000:.0f} ms)")


def report_broken_folder_trial(c):
    cat = "report over broken folders"
    d = c.folder("report")
    d.mkdir(parents=True)
    sim = d / "sim"
    code, text, hung = c.finish(c.start(["simulate", "--duration", "2", "--out", str(sim)]))
    broken = d / "runs" / "2026-01-01T00-00-00Z-rise-soft"
    broken.mkdir(parents=True)
    (broken / "command.json").write_text("{}")
    # An experiment stopped before its trajectory: null criteria, not 0.
    state = d / "state"
    proc, sock = serve_start(c, d, state)
    stopped = None
    if sock is not None:
        serve_call(sock, "enable")
        r = serve_call(sock, "run", cycles=1)
        serve_call(sock, "stop")
        s = serve_wait(sock, lambda s: s.get("experiment") is None
                       and ((s.get("recording") or {}).get("last_experiment") or {}).get("name"))
        if r and r.get("ok"):
            stopped = Path(r["path"])
        proc.send_signal(signal.SIGTERM)
    c.finish(proc)
    out = d / "out"
    folders = [str(sim), str(broken)] + ([str(stopped)] if stopped else [])
    code, text, hung = c.finish(c.start(["report", "--out", str(out), *folders]))
    md = (out / "report.md").read_text() if (out / "report.md").exists() else ""
    m = json.loads((stopped / "metrics.json").read_text()) if stopped and (stopped / "metrics.json").exists() else {}
    ok = (not hung and code == 0 and "no metrics.json" in md and (out / "path-error.png").exists()
          and (out / "joint-torques-compare.png").exists())
    c.record(cat, ok, f"report over a good, a broken and a stopped folder -> exit {code}, broken folder listed: "
             f"{'yes' if 'no metrics.json' in md else 'NO'}")
    ok = stopped is not None and m.get("rms_exy_mm", 0) is None and m.get("outcome") == "stopped"
    c.record(cat, ok, f"stopped during the approach: outcome {m.get('outcome')}, rms_exy_mm {m.get('rms_exy_mm', 'missing')}")

# --- end of the serve evidence trials -------------------------------------------------


# ---- Targets and the way back into the box (serve on the mock) ----------------------
# A validated target never faults; a plate outside the box is said so by fault-reset and
# brought back by a confirmed `recover` (docs/service.md, "Targets").

class TargetServe:
    """`dualvd serve --drive mock --no-rt` in its own folder, and `ctl --json` on it."""

    def __init__(self, c, tag, extra=()):
        self.c = c
        self.dir = c.folder(tag)
        self.dir.mkdir(parents=True)
        self.sock = self.dir / "control.sock"
        self.proc = c.start(["serve", "--drive", "mock", "--no-rt", "--socket", str(self.sock),
                             "--state-dir", str(self.dir / "state"), *extra])
        t0 = time.monotonic()
        while time.monotonic() - t0 < 30 and self.status() is None:
            time.sleep(0.05)

    def ctl(self, *args, timeout=30):
        r = subprocess.run([self.c.binary, "ctl", "--socket", str(self.sock), "--json", *args],
                           capture_output=True, text=True, timeout=timeout)
        try:
            return r.returncode, json.loads(r.stdout)
        except json.JSONDecodeError:
            return r.returncode, {"message": r.stdout + r.stderr}

    def status(self):
        if not self.sock.exists():
            return None
        code, reply = self.ctl("status")
        return reply.get("status") if code == 0 else None

    def wait(self, state, limit_s=60):
        """The status once `state` is reached with no recovery in progress (None: never)."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < limit_s:
            s = self.status()
            if s and s["state"] == state and not s.get("recovering"):
                return s
            if s and s["state"] == "fault" and state != "fault":
                return None
            time.sleep(0.05)
        return None

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        code, text, hung = self.c.finish(self.proc)
        return code == 0 and not hung and self.c.check_panic(text)


def face_target_trials(c):
    """Face targets refused with the margin; targets just inside reached without a fault."""
    srv = TargetServe(c, "faces")
    try:
        if srv.wait("idle") is None or srv.ctl("enable")[0] != 0 or srv.wait("holding") is None:
            c.record("face targets", False, "serve did not come up Holding")
            return
        box = srv.status()["targets"]["box"]
        for x, y, t in [(0, -0.08, 0), (0.06, 0, 0), (-0.06, 0, 0), (0, 0, 30), (0, 0, -30)]:
            code, reply = srv.ctl("move-to", str(x), str(y), str(t))
            m = reply.get("message", "")
            ok = code == 2 and "limits.following_error_deg" in m and "margin" in m
            c.record("face targets", ok, f"move-to {x} {y} {t}° on a face -> exit {code}"
                     f"{', margin named' if ok else ': ' + m[:120]}")
        inside = [(0, box["y_mm"][0] + 0.1, 0), (box["x_mm"][1] - 0.1, 0, 0), (box["x_mm"][0] + 0.1, 0, 0),
                  (0, 0, box["theta_deg"][1] - 0.01), (0, 0, box["theta_deg"][0] + 0.01)]
        for x_mm, y_mm, t in inside:
            args = [f"{x_mm / 1e3:.6f}", f"{y_mm / 1e3:.6f}", f"{t:.4f}", "--duration", "1"]
            code, reply = srv.ctl("move-to", *args)
            s = srv.wait("holding") if code == 0 else None
            time.sleep(0.3)
            after = srv.status() or {}
            ok = code == 0 and s is not None and after.get("state") == "holding" and after.get("fault") is None
            c.record("face targets", ok, f"move-to ({x_mm:.2f} mm, {y_mm:.2f} mm, {t:.2f}°) just inside"
                     f" -> {'held, no fault' if ok else after.get('fault') or reply.get('message', '')[:120]}")
    finally:
        c.record("face targets", srv.stop(), "SIGTERM after the face trials exits 0")


def recover_trials(c):
    """fault-reset names the face; recover refused unconfirmed, brings the plate back confirmed."""
    srv = TargetServe(c, "recover", ["--mock-start-pose", "0,-0.0805,0"])
    try:
        s = srv.wait("fault")
        c.record("recover", s is not None and s["fault"]["code"] == 3,
                 f"start 0.5 mm outside -> {s['fault']['reason'] if s else 'no fault'}")
        code, reply = srv.ctl("fault-reset")
        m = reply.get("message", "")
        ok = code == 2 and "outside the workspace box" in m and "did not get there" not in m
        c.record("recover", ok, f"fault-reset -> exit {code}{', names the face' if ok else ': ' + m[:120]}")
        seq = (srv.status() or {}).get("last_command", {}).get("seq")
        code, reply = srv.ctl("recover")
        s = srv.status() or {}
        ok = (code == 2 and "not confirmed" in reply.get("message", "") and s.get("state") == "fault"
              and s.get("last_command", {}).get("seq") == seq)
        c.record("recover", ok, f"recover without --confirm -> exit {code}, state {s.get('state')}, nothing queued")
        t0 = time.monotonic()
        code, reply = srv.ctl("recover", "--confirm")
        s = srv.wait("holding") if code == 0 else None
        wall = time.monotonic() - t0
        box = (s or {}).get("targets", {}).get("box", {})
        inside = s is not None and box and box["y_mm"][0] - 0.5 <= s["pose"]["y_m"] * 1e3
        ok = code == 0 and inside and s["fault"] is None
        c.record("recover", ok, f"recover --confirm -> {'holding inside the box' if ok else reply.get('message', '')[:120]}"
                 f" after {wall:.1f} s (wall)")
        time.sleep(0.5)
        s = srv.status() or {}
        c.record("recover", s.get("state") == "holding" and s.get("fault") is None,
                 f"0.5 s later: {s.get('state')}, the normal limits")
    finally:
        c.record("recover", srv.stop(), "SIGTERM after the recovery exits 0")
    far = TargetServe(c, "recover-far", ["--mock-start-pose", "0,-0.086,0"])
    try:
        far.wait("fault")
        code, reply = far.ctl("recover", "--confirm")
        s = far.status() or {}
        ok = code == 2 and "further out than `recover`" in reply.get("message", "") and s.get("state") == "fault"
        c.record("recover", ok, f"recover --confirm 6 mm outside -> exit {code}, state {s.get('state')}")
    finally:
        far.stop()

# ---- end of targets and the way back ------------------------------------------------

# ---- live stream: hostile handshakes (issue 18, item 7) --------------------------------
# Stalled WebSocket handshakes against the live stream of `simulate --live --paced` (the
# simulated time kept to the wall clock, so the stream lasts as long on a loaded host):
# silent TCP connections and a client that sends one HTTP header line per second must
# neither delay a real viewer nor outlive the handshake deadline (docs/telemetry.md).

LIVE_HANDSHAKE_DEADLINE_S = 2.0  # runtime/src/telemetry/live/handshake.rs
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


# ---------------------------------------------------------------------------------------
# Control socket under hostile clients (issue 18, items 1, 2 and 6): `serve` on the mock
# drive. Self-contained: only `Campaign` (record, start, finish, check_panic, notes) and
# the helpers above are used. Categories: "control socket: estop under attack",
# "control socket: deadlines and hang-ups", "control socket: files and strictness".
# ---------------------------------------------------------------------------------------

SOCKET_TRIALS = 3  # estop-under-attack repetitions
SOCKET_IDLE, SOCKET_SLOW = 16, 64


def largest_trajectory():
    """The largest trajectory `run` accepts: 64 sequence entries, one cycle of ~600 s."""
    import math
    moves = 63
    lines = ["[trajectory]", f"move_duration_s = {599.99 / moves!r}", "cycles = 1",
             "sequence = [" + ", ".join(f'"W{k}"' for k in range(moves)) + ', "W0"]', "",
             "[trajectory.waypoints]"]
    for k in range(moves):
        a = k * 2 * math.pi / moves
        lines.append(f"W{k} = [{0.02 * math.cos(a):.6f}, {0.02 * math.sin(a):.6f}, "
                     f"{5.0 * math.sin(2 * a):.4f}]")
    return "\n".join(lines) + "\n"


class Serve:
    """`dualvd serve --no-rt` on its own socket and state folder."""

    def __init__(self, c, tag):
        self.c, self.dir = c, c.folder(tag)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.sock, self.state = self.dir / "control.sock", self.dir / "state"
        self.proc = c.start(["serve", "--no-rt", "--socket", str(self.sock),
                             "--state-dir", str(self.state)])
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            try:
                self.call({"v": 1, "cmd": "status"})
                return
            except (OSError, ValueError):
                time.sleep(0.05)
        raise RuntimeError("serve never answered")

    def connect(self):
        import socket as _socket
        s = _socket.socket(_socket.AF_UNIX, _socket.SOCK_STREAM)
        s.connect(str(self.sock))
        return s

    def call(self, request, timeout=60):
        line = request if isinstance(request, bytes) else json.dumps(request).encode() + b"\n"
        s = self.connect()
        s.settimeout(timeout)
        try:
            s.sendall(line)
            f = s.makefile("rb")
            return json.loads(f.readline())
        finally:
            s.close()

    def ctl(self, *args, timeout=30):
        r = subprocess.run([self.c.binary, "ctl", "--socket", str(self.sock), "--json", *args],
                           capture_output=True, text=True, timeout=timeout)
        try:
            reply = json.loads(r.stdout.strip() or "null")
        except ValueError:
            reply = None
        return r.returncode, reply, r.stdout + r.stderr

    def stop(self):
        self.proc.send_signal(signal.SIGTERM)
        return self.c.finish(self.proc)


def socket_estop_attack_trial(c, k):
    """16 idle + 64 slow clients + the largest validation; estop taken within a period."""
    import threading
    cat = "control socket: estop under attack"
    srv = Serve(c, f"sock-estop-{k}")
    try:
        code, _, text = srv.ctl("enable")
        idle = [srv.connect() for _ in range(SOCKET_IDLE)]
        slow = [srv.connect() for _ in range(SOCKET_SLOW)]
        dripping = threading.Event()
        dripping.set()

        def drip():
            while dripping.is_set():
                for s in slow:
                    try:
                        s.send(b" ", 0x40)  # MSG_DONTWAIT
                    except OSError:
                        pass
                time.sleep(1.0)

        dripper = threading.Thread(target=drip, daemon=True)
        dripper.start()
        run = {}

        def validate():
            t0 = time.monotonic()
            run["reply"] = srv.call({"v": 1, "cmd": "run", "trajectory_toml": largest_trajectory(),
                                     "trajectory_name": "largest.toml"})
            run["s"], run["done"] = time.monotonic() - t0, time.monotonic()

        runner = threading.Thread(target=validate, daemon=True)
        runner.start()
        time.sleep(0.3)
        t0 = time.monotonic()
        reply = srv.call({"v": 1, "cmd": "estop"}, timeout=30)
        latency_ms, answered = (time.monotonic() - t0) * 1e3, time.monotonic()
        status = srv.call({"v": 1, "cmd": "status"})["status"]
        runner.join(60)
        dripping.clear()
        for s in idle + slow:
            s.close()
        queued, taken = reply.get("queued_at_cycle"), reply.get("taken_at_cycle")
        delta = None if queued is None or taken is None else taken - queued
        code, out, hung = srv.stop()
        first = None
        rolling = srv.state / "telemetry" / "rolling.csv"
        if rolling.exists():
            header, body = rows(rolling)
            for r in body:
                if int(float(r[header.index("fault")])) == 9:
                    first = int(float(r[header.index("cycle")]))
                    break
        dropped = "dropped" in (run.get("reply") or {}).get("message", "")
        ok = (reply.get("ok") is True and delta is not None and 0 <= delta <= 1 and first == taken
              and status["socket"]["connections"] >= SOCKET_IDLE + SOCKET_SLOW
              and dropped and run.get("done", 0) > answered and not hung and code == 0
              and c.check_panic(out))
        c.record(cat, ok, f"estop reply {latency_ms:.1f} ms, taken {delta} period(s) after the line "
                          f"(telemetry: cycle {first}), {status['socket']['connections']} connections open, "
                          f"validation {run.get('s', float('nan')):.2f} s, run {'dropped' if dropped else 'NOT dropped'}")
        c.notes.append(f"- estop under {SOCKET_IDLE} idle + {SOCKET_SLOW} slow clients and a validation of "
                       f"the largest legal trajectory (trial {k + 1}): reply **{latency_ms:.1f} ms**, taken "
                       f"**{delta}** period(s) after its line; that validation took {run.get('s', float('nan')):.2f} s")
    except Exception as e:  # a trial never takes the campaign down
        c.record(cat, False, f"trial {k}: {e!r}")
        if srv.proc.poll() is None:
            srv.proc.kill()
            c.finish(srv.proc)


def socket_deadline_trials(c):
    """A byte a second, an idle connection: closed by the 5 s total deadline; a run whose
    client was killed is not executed."""
    import socket as _socket
    cat = "control socket: deadlines and hang-ups"
    srv = Serve(c, "sock-deadline")
    try:
        for drip in (True, False):
            s = srv.connect()
            s.settimeout(0.2)
            t0, closed, said = time.monotonic(), None, b""
            last = 0.0
            while time.monotonic() - t0 < 30 and closed is None:
                if drip and time.monotonic() - last >= 1.0:
                    last = time.monotonic()
                    try:
                        s.send(b" ")
                    except OSError:
                        drip = False
                try:
                    got = s.recv(512)
                    if not got:
                        closed = time.monotonic() - t0
                    said += got
                except _socket.timeout:
                    pass
                except OSError:
                    closed = time.monotonic() - t0
            s.close()
            kind = "one byte a second" if last else "idle"
            c.record(cat, closed is not None and b"within 5 s" in said,
                     f"{kind} client closed after {closed if closed is None else round(closed, 2)} s")
        srv.ctl("enable")
        big = srv.dir / "largest.toml"
        big.write_text(largest_trajectory())
        ctl = subprocess.Popen([c.binary, "ctl", "--socket", str(srv.sock), "run", "--trajectory",
                                str(big)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(0.5)
        ctl.kill()
        ctl.wait()
        code, reply, _ = srv.ctl("runs")
        folders = list((srv.state / "runs").glob("*")) if (srv.state / "runs").exists() else []
        state = srv.call({"v": 1, "cmd": "status"})["status"]["state"]
        code, out, hung = srv.stop()
        ok = (reply is not None and reply.get("runs") == [] and not folders and state == "holding"
              and "dropped `run`" in out and not hung and c.check_panic(out))
        c.record(cat, ok, f"run whose ctl was killed: {len(folders)} folder(s), state {state}")
    except Exception as e:
        c.record(cat, False, repr(e))
        if srv.proc.poll() is None:
            srv.proc.kill()
            c.finish(srv.proc)


def socket_files_and_strict_trials(c):
    """ctl refuses special files before sending; the daemon takes no path, quotes no text;
    duplicate keys, non-finite numbers, `status --watch | head -1`."""
    import socket as _socket
    cat = "control socket: files and strictness"
    d = c.folder("sock-files")
    d.mkdir(parents=True, exist_ok=True)
    fifo, big = d / "t.fifo", d / "big.toml"
    os.mkfifo(fifo)
    big.write_bytes(b"#" * (40 * 1024))
    for f, words, label in ((fifo, "a FIFO", "a FIFO"),
                            (Path("/dev/zero"), "a character device", "/dev/zero"),
                            (d, "a directory", "a directory"),
                            (big, "32768-byte limit", "a 40 KiB file")):
        silent = d / "silent.sock"
        if silent.exists():
            silent.unlink()
        lst = _socket.socket(_socket.AF_UNIX, _socket.SOCK_STREAM)
        lst.bind(str(silent))
        lst.listen(4)
        lst.setblocking(False)
        r = subprocess.run([c.binary, "ctl", "--socket", str(silent), "run", "--trajectory", str(f)],
                           capture_output=True, text=True, timeout=30)
        try:
            lst.accept()
            sent = True
        except BlockingIOError:
            sent = False
        lst.close()
        ok = r.returncode == 2 and str(f) in r.stderr and words in r.stderr and not sent
        c.record(cat, ok, f"ctl run --trajectory <{label}>: exit {r.returncode}, "
                          f"{'SENT' if sent else 'nothing sent'}")
    srv = Serve(c, "sock-strict")
    try:
        srv.ctl("enable")
        r = srv.call(b'{"v":1,"cmd":"run","trajectory":"/etc/passwd"}\n')
        c.record(cat, r.get("error") == "bad-request" and "trajectory_toml" in r.get("message", ""),
                 f"a trajectory path in a request -> {r.get('error')}")
        secret = d / "secret.toml"
        secret.write_text("root:$6$saltsalt$hashhash:19000:0:99999:7:::\n")
        code, reply, text = srv.ctl("run", "--trajectory", str(secret))
        c.record(cat, code == 2 and "$6$" not in text and "saltsalt" not in text,
                 f"a file whose first line is a password hash -> exit {code}, text not quoted")
        r = srv.call(b'{"v":1,"cmd":"status","cmd":"estop"}\n')
        state = srv.call({"v": 1, "cmd": "status"})["status"]["state"]
        c.record(cat, r.get("error") == "bad-request" and state == "holding",
                 f"duplicate keys status/estop -> {r.get('error')}, state {state}")
        code, _, text = srv.ctl("move-to", "nan", "0", "0")
        c.record(cat, code == 2 and "X_M" in text and "not a finite number" in text,
                 f"move-to nan -> exit {code}")
        w = subprocess.Popen(f"'{c.binary}' ctl --socket '{srv.sock}' status --watch | head -1",
                             shell=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        out, err = w.communicate(timeout=30)
        c.record(cat, w.returncode == 0 and "panicked" not in err,
                 f"status --watch | head -1 -> exit {w.returncode}, {'panic' if 'panicked' in err else 'quiet'}")
        code, out, hung = srv.stop()
        c.record(cat, code == 0 and not hung and c.check_panic(out), f"serve after the trials -> exit {code}")
    except Exception as e:
        c.record(cat, False, repr(e))
        if srv.proc.poll() is None:
            srv.proc.kill()
            c.finish(srv.proc)


def socket_trials(c):
    for k in range(SOCKET_TRIALS):
        socket_estop_attack_trial(c, k)
    socket_deadline_trials(c)
    socket_files_and_strict_trials(c)

# --- end of the control socket block ---------------------------------------------------
def bin_label(path):
    """The binary the trials ran, relative to the repository when inside it."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(REPO))
    except ValueError:
        return str(p)


def write_report(c, args, fuzz, elapsed_s):
    categories = list(c.results.items())
    total = sum(len(v) for _, v in categories) - (1 if fuzz else 0) + (fuzz or {}).get("trials", 0)
    lines = [
        "# Reliability campaign",
        "",
        "Regenerated by `scripts/reliability-campaign.py` on every run of the test command",
        "(`scripts/test-all.sh`, so on every CI run); compare a new campaign against this one.",
        f"All trials run `{bin_label(args.bin)}` on the **simulated** plant (mock drive, `--no-rt`).",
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
        *c.notes,
        "",
    ]
    if LIVE_VIEWER_MS:
        lines += ["Live stream, the viewer's time to `serverInfo` with the stalled handshakes open: "
                  + ", ".join(f"{w}: {'NONE' if ms is None else f'{ms:.0f} ms'}" for w, ms in LIVE_VIEWER_MS)
                  + ".", ""]
    if c.measured:
        lines += ["Measured:", ""] + [f"- {m}" for m in c.measured] + [""]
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
              "- *face targets*: `serve` refuses `move-to` onto each face of the workspace box naming the margin"
              " (`limits.following_error_deg`), and targets 0.1 mm / 0.01° inside the shrunk box end Holding, no fault.",
              "- *recover*: a plate started 0.5 mm outside: `fault-reset` names the face, `recover` without"
              " `--confirm` changes nothing, with it the plate holds inside the box; 6 mm outside it is refused.",
              "- *control socket*: `serve` under 16 idle + 64 slow clients and the largest validation answers"
              " `estop` taken ≤ 1 period after its line (the rolling log's first estop row is that cycle) and"
              " drops the run; idle and 1-byte/s clients are closed by the 5 s deadline; a run whose `ctl` was"
              " killed is not executed; `ctl` refuses FIFOs, devices, directories and big files before sending;"
              " no path, no quoted text, no duplicate keys, no NaN; `status --watch | head -1` quiet.",
              "- *live stream*: during `simulate --live --paced`, 3 TCP connections that send nothing"
              " (and, every other trial, one that sends an HTTP header line per second): a WebSocket"
              " viewer gets `serverInfo` while every stalled one is still open, the server closes each"
              " stalled one (2 s handshake deadline) while the simulation goes on, the log has the"
              " `ws://` address, the viewer's connect and one line per stalled handshake, exit 0.",
              "- *serve: full state disk*: a 20 MB tmpfs as `--state-dir`: the default 45 s run is refused up front"
              " (free space below its expected size); a 6 s run whose disk is filled 2 s in ends `recording-failed`"
              " in metrics.json, `runs` and status, `telemetry.incomplete.csv` kept with exactly the rows metrics.json"
              " counts; SIGTERM exits 4 with rt-stats.json in the state folder and at most 8 log lines naming the full"
              " disk; RSS grows < 1 MiB over 20 s idle on the full disk.",
              "- *serve: SIGKILL mid-trajectory*: killed 1–5 s into an experiment, the crash CSV ends ≤ 150 ms before"
              " the kill; the restart finishes the folder as `interrupted` (`telemetry.interrupted-*.csv`) and the"
              " status shows it.",
              "- *report over broken folders*: a folder without metrics.json gets a line and the others are compared"
              " (exit 0, path-error and side-by-side torque figures drawn); an experiment stopped during its approach"
              " has null criteria.",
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
    ap.add_argument("--only", choices=["serve-evidence"], default=None,
                    help="run only this block of trials (the table is then partial)")
    args = ap.parse_args()
    if not os.access(args.bin, os.X_OK):
        sys.exit(f"reliability-campaign: {args.bin} is not an executable (cargo build --release -p dualvd)")
    rng = random.Random(args.seed)
    work = tempfile.mkdtemp(prefix="dualv-campaign-")
    c = Campaign(args.bin, work)
    t0 = time.monotonic()
    try:
        if args.only == "serve-evidence":
            serve_full_disk_trial(c)
            serve_sigkill_trials(c, rng)
            report_broken_folder_trial(c)
            ok = write_report(c, args, None, time.monotonic() - t0)
            print(f"reliability-campaign: wrote {args.out} and {args.json}")
            sys.exit(0 if ok else 1)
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
        socket_trials(c)
        face_target_trials(c)
        recover_trials(c)
        live_stream_trials(c)
        serve_full_disk_trial(c)
        serve_sigkill_trials(c, rng)
        report_broken_folder_trial(c)
        fuzz = config_fuzz(c, args.config_fuzz_json)
        ok = write_report(c, args, fuzz, time.monotonic() - t0)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"reliability-campaign: wrote {args.out} and {args.json}")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
