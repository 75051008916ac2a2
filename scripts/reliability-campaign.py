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
two runs into one folder, SIGKILL (rows of the crash file whole), `serve`'s evidence
(a full state disk, SIGKILL mid-trajectory and the restart, `report` over broken
folders), and the configuration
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
import csv
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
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
        "",
    ]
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
