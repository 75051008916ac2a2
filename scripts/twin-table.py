#!/usr/bin/env python3
"""The table an engineer asks of the twin (issue 21, item 6): predicted RMS_exy, RMS_etheta,
E and the per-period torque steps on config/dual-v-twin.toml (a SIMULATED plant fitted to
the paper, docs/fit-plant.md) for each gain set under RISE and both adaptive laws, at
10 kHz and the CAN files' 900 Hz and 500 Hz, both scenarios, mean over --seeds runs.

A gain set the configuration check refuses at a rate (unstable, or too little margin, on
the twin's heavier plant) is reported as refused, with the reason, not simulated.

    scripts/twin-table.py --dualvd target/release/dualvd --out out/twin-table
writes OUT/twin-table.json and OUT/twin-table.md (the markdown is what docs/simulation.md
shows).
"""
import argparse
import json
import pathlib
import re
import subprocess
import sys

LAWS = ["rise", "rise-adaptive", "rise-adaptive-torque"]
RATES = [10000.0, 900.0, 500.0]
SCENARIOS = ["nominal", "payload"]


def variant(text: str, rate: float, gains: str) -> str:
    text, n = re.subn(r"(?m)^rate_hz = 10000\.0", f"rate_hz = {rate}", text, count=1)
    if n != 1:
        sys.exit("twin-table: no `rate_hz = 10000.0` line in the twin")
    text, n = re.subn(r'(?m)^gains = "soft"', f'gains = "{gains}"', text, count=1)
    if n != 1:
        sys.exit('twin-table: no `gains = "soft"` line in the twin')
    return text


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dualvd", default="target/release/dualvd")
    ap.add_argument("--config", default="config/dual-v-twin.toml")
    ap.add_argument("--sets", default="paper,soft,tuned")
    ap.add_argument("--extra-sets", default="", help="FILE.toml with more [gains.*] sets to append")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=44.8)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    base = pathlib.Path(a.config).read_text()
    if a.extra_sets:
        base += "\n" + pathlib.Path(a.extra_sets).read_text()
    rows = []
    for rate in RATES:
        for gains in a.sets.split(","):
            cfg = out / f"twin-{int(rate)}-{gains}.toml"
            cfg.write_text(variant(base, rate, gains))
            check = subprocess.run([a.dualvd, "check-config", str(cfg)], capture_output=True, text=True)
            if check.returncode != 0:
                reason = next((l for l in check.stderr.splitlines() if "error" in l), check.stderr.strip())
                for law in LAWS:
                    rows.append({"rate_hz": rate, "gains": gains, "law": law, "refused": reason})
                print(f"{int(rate)} Hz {gains}: refused", file=sys.stderr)
                continue
            for law in LAWS:
                row = {"rate_hz": rate, "gains": gains, "law": law}
                for sc in SCENARIOS:
                    d = out / f"{int(rate)}-{gains}-{law}-{sc}"
                    r = subprocess.run(
                        [a.dualvd, "simulate", "--config", str(cfg), "--law", law, "--gains", gains,
                         "--scenario", sc, "--duration", str(a.duration), "--seeds", str(a.seeds),
                         "--telemetry-every", "1000", "--out", str(d)],
                        capture_output=True, text=True)
                    if r.returncode != 0:
                        lines = (r.stderr or r.stdout or "").strip().splitlines()
                        row[sc] = {"failed": lines[-1] if lines else f"exit status {r.returncode}"}
                        continue
                    runs = json.loads((d / "metrics.json").read_text()).get("per_seed")
                    if not runs:
                        runs = [json.loads((d / "metrics.json").read_text())]
                    mean = lambda k: sum(m[k] for m in runs) / len(runs)
                    row[sc] = {k: mean(k) for k in ["rms_exy_mm", "rms_etheta_deg", "energy_nm",
                                                    "mean_abs_torque_nm", "peak_abs_torque_nm",
                                                    "torque_step_p99_nm", "torque_step_rms_nm"]}
                    row[sc]["runs"] = len(runs)
                rows.append(row)
                print(f"{int(rate)} Hz {gains} {law}: done", file=sys.stderr)
    (out / "twin-table.json").write_text(json.dumps(rows, indent=1))
    md = ["| rate | gains | law | nominal RMS_exy (mm) | RMS_eθ (deg) | E (N·m, at the rate) | Δτ p99 (N·m) "
          "| payload RMS_exy (mm) | RMS_eθ (deg) | E | Δτ p99 |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        head = f"| {int(r['rate_hz'])} Hz | {r['gains']} | {r['law']} "
        if "refused" in r:
            why = r["refused"]
            short = ("unstable (linear screen)" if " is unstable " in why
                     else "too little stability margin (linear screen)" if "too little stability margin" in why
                     else "faults in the closed-loop screen (" + why.split("faulted at ")[-1][:110] + ")" if "faulted" in why
                     else why[:80])
            md.append(head + f"| refused by the configuration check: {short} |||||||| ")
            continue
        cells = []
        for sc in SCENARIOS:
            m = r[sc]
            if "failed" in m:
                cells += [f"faulted: {m['failed'][:60]}", "", "", ""]
            else:
                cells += [f"{m['rms_exy_mm']:.4f}", f"{m['rms_etheta_deg']:.4f}", f"{m['energy_nm']:.3g}",
                          f"{m['torque_step_p99_nm']:.3f}"]
        md.append(head + "| " + " | ".join(cells) + " |")
    (out / "twin-table.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
