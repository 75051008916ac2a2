#!/usr/bin/env python3
"""Simulation results judged over seeds, not to the last bit (issue 20).

A last-bit change in the plant (another evaluation order, a cheaper but equal formula)
eventually makes one encoder count round the other way; in the RISE laws the sgn(e2)
decisions and the integral keep that difference, so their numbers move by about as much
as another encoder seed moves them. What must hold is equality in distribution:

  * RISE laws (rise, rise-adaptive, rise-adaptive-torque): for every law x scenario and
    every criterion, the mean over the seeds lies within 2 combined standard errors of
    the reference's mean: |z| <= 2 with z = (mean - mean_ref) / sqrt(se^2 + se_ref^2),
    se = sd / sqrt(n) (sample sd, n - 1).
  * pd and computed-torque (no sign term: a last-bit change stays a last-bit change):
    every criterion's mean within 1e-6 relative of the reference's.
  * A criterion that does not vary over the seeds in either run (the Θ̂ of a law that
    does not adapt, the RISE integral of PD) must stay within 1e-6 relative as well.

Subcommands:
  run BINARY --out FILE [--seeds 8] [--duration 40] [--laws a,b] [--scenarios a,b]
      [--commit C]
      runs `BINARY simulate --seeds N` for every law x scenario (soft gains) and writes
      every seed's criteria to FILE (the reference file, or the current results).
  compare CURRENT REFERENCE [--table OUT.json]
      applies the rule above, prints the table (mean, se, z or relative difference per
      law x scenario x criterion) and exits 1 if anything fails.
A results file made by `run` on the code before a change is the reference the change is
judged against; tests/tests/sim_equivalence.rs applies the same rule to a short case.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

LAWS = ["pd", "computed-torque", "rise", "rise-adaptive", "rise-adaptive-torque"]
SCENARIOS = ["nominal", "payload"]
# Laws without the sign term: judged to 1e-6 relative.
DETERMINISTIC_LAWS = {"pd", "computed-torque"}
RELATIVE_TOLERANCE = 1e-6
Z_LIMIT = 2.0
# Every criterion of metrics.json (the real-time factor is a speed, not a result).
CRITERIA = [
    ("rms_exy_mm", lambda m: m["rms_exy_mm"]),
    ("rms_etheta_deg", lambda m: m["rms_etheta_deg"]),
    ("energy_nm", lambda m: m["energy_nm"]),
    ("mean_abs_torque_nm", lambda m: m["mean_abs_torque_nm"]),
    ("peak_abs_torque_nm", lambda m: m["peak_abs_torque_nm"]),
    ("rms_exy_first_cycles_mm", lambda m: m["rms_exy_first_cycles_mm"]),
    ("rms_exy_last_cycles_mm", lambda m: m["rms_exy_last_cycles_mm"]),
    ("rise_integral_final_nm", lambda m: m["rise_integral_final_nm"]),
    ("m_tp_hat_final", lambda m: m["m_tp_hat_final"]),
    ("i_tp_hat_final", lambda m: m["i_tp_hat_final"]),
    ("m_tp_hat_last_cycle_mean", lambda m: m["m_tp_hat_cycles"]["last_cycle_mean"]),
    ("i_tp_hat_last_cycle_mean", lambda m: m["i_tp_hat_cycles"]["last_cycle_mean"]),
    ("m_tp_hat_last_cycle_swing", lambda m: m["m_tp_hat_cycles"]["last_cycle_swing"]),
    ("i_tp_hat_last_cycle_swing", lambda m: m["i_tp_hat_cycles"]["last_cycle_swing"]),
    ("m_tp_hat_drift_per_cycle", lambda m: m["m_tp_hat_cycles"]["drift_per_cycle"]),
    ("i_tp_hat_drift_per_cycle", lambda m: m["i_tp_hat_cycles"]["drift_per_cycle"]),
]


def run(args):
    laws = args.laws.split(",")
    scenarios = args.scenarios.split(",")
    for law in laws:
        if law not in LAWS:
            sys.exit(f"--laws: unknown law `{law}` (allowed: {', '.join(LAWS)})")
    for s in scenarios:
        if s not in SCENARIOS:
            sys.exit(f"--scenarios: unknown scenario `{s}` (allowed: {', '.join(SCENARIOS)})")
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for law in laws:
            for scenario in scenarios:
                out = os.path.join(tmp, f"{law}-{scenario}")
                cmd = [args.binary, "simulate", "--law", law, "--scenario", scenario,
                       "--gains", "soft", "--duration", str(args.duration),
                       "--seeds", str(args.seeds), "--out", out]
                done = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                if done.returncode != 0:
                    sys.exit(f"{' '.join(cmd)} failed: {done.stderr}")
                m = json.load(open(os.path.join(out, "metrics.json")))
                runs[f"{law}/{scenario}"] = {
                    "per_seed": [{name: get(s) for name, get in CRITERIA} for s in m["per_seed"]],
                }
                print(f"  {law}/{scenario}: {args.seeds} seeds done", file=sys.stderr)
    doc = {
        "what": "every seed's criteria of `dualvd simulate --law L --scenario S --gains soft "
                f"--duration {args.duration} --seeds {args.seeds}` (embedded configuration), "
                "for scripts/sim-equivalence.py compare",
        "commit": args.commit,
        "duration_s": args.duration,
        "seeds": args.seeds,
        "gains": "soft",
        "runs": runs,
    }
    with open(args.out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")


def moments(values):
    n = len(values)
    mean = sum(values) / n
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return mean, sd, sd / math.sqrt(n)


def judge(law, cur, ref):
    """One criterion: a dict with the means, standard errors, z or relative difference."""
    if any(v is None for v in cur + ref):
        ok = all(v is None for v in cur + ref)
        return {"rule": "absent", "ok": ok}
    mean, sd, se = moments(cur)
    mean_r, sd_r, se_r = moments(ref)
    scale = max(abs(mean), abs(mean_r))
    rel = 0.0 if mean == mean_r else abs(mean - mean_r) / scale
    row = {"mean": mean, "sd": sd, "se": se, "mean_ref": mean_r, "sd_ref": sd_r, "se_ref": se_r,
           "relative_difference": rel}
    combined = math.hypot(se, se_r)
    if law in DETERMINISTIC_LAWS or combined == 0.0:
        row.update(rule=f"relative <= {RELATIVE_TOLERANCE:g}", ok=rel <= RELATIVE_TOLERANCE)
    else:
        z = (mean - mean_r) / combined
        row.update(rule=f"|z| <= {Z_LIMIT:g}", z=z, ok=abs(z) <= Z_LIMIT)
    return row


def compare(args):
    cur = json.load(open(args.current))
    ref = json.load(open(args.reference))
    if (cur["duration_s"], cur["gains"]) != (ref["duration_s"], ref["gains"]):
        sys.exit(f"{args.current} and {args.reference} are not the same runs "
                 f"(duration {cur['duration_s']} / {ref['duration_s']} s, gains {cur['gains']} / {ref['gains']})")
    table, failed = [], []
    for key, r in ref["runs"].items():
        if key not in cur["runs"]:
            sys.exit(f"{args.current} lacks {key}, which {args.reference} has")
        law, scenario = key.split("/")
        c_seeds, r_seeds = cur["runs"][key]["per_seed"], r["per_seed"]
        for name, _ in CRITERIA:
            row = judge(law, [s[name] for s in c_seeds], [s[name] for s in r_seeds])
            row.update(law=law, scenario=scenario, criterion=name, seeds=len(c_seeds), seeds_ref=len(r_seeds))
            table.append(row)
            if not row["ok"]:
                failed.append(row)
    for row in table:
        if row["rule"] == "absent":
            continue
        judged = f"z {row['z']:+6.2f}" if "z" in row else f"rel {row['relative_difference']:.1e}"
        print(f"{'ok  ' if row['ok'] else 'FAIL'} {row['law']:21} {row['scenario']:8} {row['criterion']:26} "
              f"{row['mean']:.6g} ± {row['se']:.2g} (ref {row['mean_ref']:.6g} ± {row['se_ref']:.2g})  {judged}")
    zs = [abs(r["z"]) for r in table if "z" in r]
    rels = [r["relative_difference"] for r in table if r.get("law") in DETERMINISTIC_LAWS and "relative_difference" in r]
    summary = {
        "judged": sum(1 for r in table if r["rule"] != "absent"),
        "failed": len(failed),
        "z_rule": {"count": len(zs), "max_abs_z": max(zs, default=None),
                   "mean_abs_z": sum(zs) / len(zs) if zs else None},
        "pd_and_computed_torque_max_relative_difference": max(rels, default=None),
    }
    print(json.dumps(summary, indent=1))
    if args.table:
        with open(args.table, "w") as f:
            json.dump({"what": "scripts/sim-equivalence.py compare: the current results against "
                               f"{os.path.basename(args.reference)} (commit {ref.get('commit')}); "
                               "se = sd / sqrt(seeds); RISE laws: |z| <= 2 over the combined standard "
                               "error; pd and computed-torque (and criteria without spread): relative "
                               "difference of the means <= 1e-6",
                       "summary": summary, "table": table}, f, indent=1)
            f.write("\n")
    if failed:
        print(f"NOT EQUIVALENT: {len(failed)} of {summary['judged']} criteria", file=sys.stderr)
        sys.exit(1)
    print(f"equivalent: all {summary['judged']} criteria (vs {args.reference})")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run")
    r.add_argument("binary")
    r.add_argument("--out", required=True)
    r.add_argument("--seeds", type=int, default=8)
    r.add_argument("--duration", type=float, default=40.0)
    r.add_argument("--laws", default=",".join(LAWS))
    r.add_argument("--scenarios", default=",".join(SCENARIOS))
    r.add_argument("--commit", default=None, help="the commit BINARY was built from (recorded)")
    c = sub.add_parser("compare")
    c.add_argument("current")
    c.add_argument("reference")
    c.add_argument("--table", default=None, help="also write the table as JSON")
    args = p.parse_args()
    if args.command == "run":
        if args.seeds < 2:
            sys.exit("--seeds must be at least 2 (a standard error needs two)")
        run(args)
    else:
        compare(args)


if __name__ == "__main__":
    main()
