"""Shared pieces of the CANopen interoperability tests: the configuration, the dualvd
processes, the robot's starting joint angles, telemetry, and the VM adaptation."""

import math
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


def config(tmp, heartbeat_consumer_ms=None, name="dual-v-canopen.toml"):
    """The shipped CAN configuration on the test interface (vcan has no bit timing: the
    bus-load limit is lifted, as in tests/tests/vcan.rs)."""
    if heartbeat_consumer_ms is None:
        heartbeat_consumer_ms = 5000 if emulated_cpu() else 300
    text = shipped_config_text()
    subs = [("max_bus_load_percent = 60.0", "max_bus_load_percent = 95.0"),
            ('interface = "can0"', f'interface = "{iface()}"'),
            ("substeps = 8 ", "substeps = 4 "),
            ("heartbeat_consumer_ms = 300 ", f"heartbeat_consumer_ms = {heartbeat_consumer_ms} ")]
    if emulated_cpu():
        subs.append(("pdo_timeout_cycles = 3 ", "pdo_timeout_cycles = 3\nsync_timeout_us = 250000 "))
    for a, b in subs:
        assert a in text, f"the shipped configuration changed: no '{a}'"
        text = text.replace(a, b)
    path = pathlib.Path(tmp) / name
    path.write_text(text)
    return path


def load_config(path):
    return tomllib.loads(pathlib.Path(path).read_text())


def start_joints(cfg):
    """Joint angles (rad) of the pose O = (0, 0, 0) by the configuration's inverse
    kinematics: q_i = atan2(C_i - A_i) + sigma_i acos((lp^2 + h^2 - ld^2) / (2 lp h)),
    legs 1-2 on P1 = (-d/2, 0), legs 3-4 on P2 = (d/2, 0)."""
    g = cfg["geometry"]
    half = g["plate_joint_spacing_m"] / 2
    lp, ld = g["crank_length_m"], g["coupler_length_m"]
    out = []
    for leg, (a, sigma) in enumerate(zip(g["base_joints_m"], g["working_modes"])):
        c = (-half, 0.0) if leg < 2 else (half, 0.0)
        vx, vy = c[0] - a[0], c[1] - a[1]
        h = math.hypot(vx, vy)
        out.append(math.atan2(vy, vx) + sigma * math.acos((lp * lp + h * h - ld * ld) / (2 * lp * h)))
    return out


def spawn(args):
    return subprocess.Popen([dualvd()] + [str(a) for a in args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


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
