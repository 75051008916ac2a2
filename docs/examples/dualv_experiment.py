#!/usr/bin/env python3
"""Drive one experiment on a running `dualvd serve`, with the standard library only.

    python3 dualv_experiment.py [--socket /run/dualv/control.sock] [--law rise]
        [--gains soft] [--cycles 1] [--trajectory FILE]

Enables the drives if the service is Idle, starts a run, waits until the experiment has
ended and its files are committed (the status names it as `recording.last_experiment`),
prints the experiment's folder and its metrics, and exits 0 (2 if the daemon refused a
command, the experiment ended in a fault or its recording failed, 1 if there is no
daemon). Protocol: docs/control-protocol.md.
"""
import argparse
import json
import os
import socket
import sys
import time


class Refused(Exception):
    pass


class Client:
    def __init__(self, path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.connect(path)
        self.file = self.sock.makefile("rwb")

    def call(self, cmd, **fields):
        request = {"v": 1, "cmd": cmd}
        request.update({k: v for k, v in fields.items() if v is not None})
        self.file.write(json.dumps(request).encode() + b"\n")
        self.file.flush()
        line = self.file.readline()
        if not line:
            raise ConnectionError("the daemon closed the connection")
        reply = json.loads(line)
        if not reply["ok"]:
            raise Refused("%s %s: %s" % (cmd, reply["error"], reply["message"]))
        return reply

    def status(self):
        return self.call("status")["status"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--socket", default="/run/dualv/control.sock")
    ap.add_argument("--law")
    ap.add_argument("--gains")
    ap.add_argument("--cycles", type=int)
    ap.add_argument("--trajectory")
    ap.add_argument("--timeout", type=float, default=600.0)
    args = ap.parse_args()
    try:
        client = Client(args.socket)
    except OSError as e:
        print("no daemon on %s: %s" % (args.socket, e), file=sys.stderr)
        return 1
    try:
        if client.status()["state"] == "idle":
            client.call("enable")
        # The daemon opens no file for a client: send the trajectory's text.
        text = name = None
        if args.trajectory:
            with open(args.trajectory, encoding="utf-8") as f:
                text = f.read()
            name = os.path.basename(args.trajectory)
        run = client.call("run", law=args.law, gains=args.gains, cycles=args.cycles,
                          trajectory_toml=text, trajectory_name=name)
        print("experiment %s started (%.1f s), folder %s"
              % (run["experiment"], run["duration_s"], run["path"]))
        deadline = time.monotonic() + args.timeout
        while True:
            s = client.status()
            # The experiment is over and its files are committed once the status shows
            # it as the last experiment (docs/service.md, Experiments on disk).
            last = (s.get("recording") or {}).get("last_experiment") or {}
            if last.get("name") == run["experiment"]:
                break
            if time.monotonic() > deadline:
                client.call("stop")
                print("timed out: stopped", file=sys.stderr)
                return 2
            time.sleep(0.2)
        with open(os.path.join(run["path"], "metrics.json")) as f:
            m = json.load(f)
        mm = lambda v, d: "-" if v is None else "%.*f" % (d, v)
        print("%s: %s, RMS_exy %s mm, RMS_etheta %s deg, E %s N.m"
              % (m["name"], m["outcome"], mm(m["rms_exy_mm"], 4), mm(m["rms_etheta_deg"], 4),
                 mm(m["energy_nm"], 1)))
        if m["outcome"] == "fault":
            print("FAULT: %s" % m["fault"], file=sys.stderr)
            return 2
        if m["outcome"] == "recording-failed":
            print("the recording failed: %s" % m["recording"]["telemetry_csv"]["first_error"],
                  file=sys.stderr)
            return 2
        return 0
    except Refused as e:
        print("refused: %s" % e, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
