"""Shared pieces of the CANopen interoperability tests: the configuration, the dualvd
processes, the robot's starting joint angles, telemetry, and the VM adaptation."""

import os
import pathlib
import shutil
import subprocess
import time
import tomllib

HERE = pathlib.Path(__file__).resolve().parent


def iface():
    v = os.environ.get("DUALV_VCAN_IFACE")
    assert v, "DUALV_VCAN_IFACE names the vcan interface (run through scripts/canopen-interop.sh)"
    return v


def dualvd():
    p = os.environ.get("DUALVD_BIN") or shutil.which("dualvd")
    assert p, "dualvd on PATH or DUALVD_BIN"
    return p


def emulated_cpu():
    """True in the qemu TCG VM of scripts/vcan-tests.sh (as tests/tests/vcan.rs): the runs
    then use --time-base cycles, a 250 ms SYNC wait and long heartbeat-consumer times."""
    return bool(os.environ.get("DUALV_VCAN_EMULATED_CPU"))


def shipped_config_text():
    for p in (HERE / "dual-v-can.toml", HERE.parent.parent / "config" / "dual-v-can.toml"):
        if p.is_file():
            return p.read_text()
    raise AssertionError("config/dual-v-can.toml not found next to the tests")


RATE_HZ = 500.0


def config(tmp, heartbeat_consumer_ms=None, sync_timeout_us=250000, extra_can="", name="dual-v-canopen.toml",
           replace=()):
    """The shipped CAN configuration on the test interface (vcan has no bit timing: the
    bus-load limit is lifted, as in tests/tests/vcan.rs). `sync_timeout_us` only in the VM."""
    if heartbeat_consumer_ms is None:
        heartbeat_consumer_ms = 5000 if emulated_cpu() else 300
    text = shipped_config_text()
    subs = [("max_bus_load_percent = 60.0", "max_bus_load_percent = 95.0"),
            ('interface = "can0"', f'interface = "{iface()}"'),
            ("substeps = 8 ", "substeps = 4 "),
            ("heartbeat_consumer_ms = 300 ", f"heartbeat_consumer_ms = {heartbeat_consumer_ms} ")]
    if emulated_cpu():
        subs.append(("pdo_timeout_cycles = 3 ", f"pdo_timeout_cycles = 3\nsync_timeout_us = {sync_timeout_us} "))
    subs.extend(replace)   # (shipped text, test text): keys the shipped file already has
    for a, b in subs:
        assert a in text, f"the shipped configuration changed: no '{a}'"
        text = text.replace(a, b)
    if extra_can:   # more [can] keys (and sub-tables: they must come last in the file)
        headers = [line.split("#")[0].strip() for line in text.splitlines() if line.startswith("[")]
        assert headers[-1] == "[can]", f"[can] is not the last table of the configuration: {headers[-1]}"
        text = text.rstrip() + "\n" + extra_can
    path = pathlib.Path(tmp) / name
    path.write_text(text)
    return path


def load_config(path):
    return tomllib.loads(pathlib.Path(path).read_text())


def spawn(args):
    every = range(os.cpu_count() or 1)
    return subprocess.Popen([dualvd()] + [str(a) for a in args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: os.sched_setaffinity(0, every))


def run_daemon(cfg, out, duration):
    return spawn(["run", "--drive", "can", "--time-base", "cycles" if emulated_cpu() else "wall",
                  "--config", cfg, "--duration", duration, "--out", out])


def emulator(cfg, control=None):
    args = ["emulate", "--iface", iface(), "--config", cfg]
    if control:
        args += ["--control", control]
    p = spawn(args)
    time.sleep(0.5)
    return p


def finish(p, timeout):
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        raise AssertionError(f"dualvd did not end within {timeout} s:\n{out}\n{err}")
    return p.returncode, out + "\n" + err


def stop(p, timeout=10):
    if p.poll() is None:
        p.terminate()
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return p.returncode, out + "\n" + err


def telemetry(folder):
    lines = (pathlib.Path(folder) / "telemetry.csv").read_text().splitlines()
    header = lines[0].split(",")
    rows = [[float(v) for v in line.split(",")] for line in lines[1:] if line]
    return header, rows


def column(header, rows, name):
    i = header.index(name)
    return [r[i] for r in rows]


def say(*a):
    print(*a, flush=True)
