#!/usr/bin/env bash
# Speed of the full offline closed loop (law + rigid-body plant + reference + criteria +
# telemetry.csv): `dualvd simulate` for 40 s at 10 kHz, every law x both scenarios, soft
# gains, pinned to one core (taskset -c $BENCH_CPU, default 0). Writes bench/sim-speed.json.
#
# Per run it records the process's wall time and user/system CPU time (getrusage of the
# child), the real-time factor on user CPU time and on wall time, the inner loop's own
# factor from metrics.json, and the load average before the run. The machine may be
# shared: the CPU-time factor is the one that load does not move much; both are reported.
#
#   scripts/bench-sim.sh                      # the current build
#   scripts/bench-sim.sh --baseline OLD_BIN   # also OLD_BIN, alternating run by run
#   scripts/bench-sim.sh --repeat 3           # 3 rounds (median reported per run)
#
# Every run's rms_exy_mm, rms_etheta_deg, energy_nm, m_tp_hat_final and i_tp_hat_final
# are compared with bench/sim-results-4368e2e.json (the results of commit 4368e2e, before
# the speed work) to 4 significant digits; the script prints "results unchanged" or
# names the run and value that moved, and exits non-zero in that case.
# A benchmark, not a test: the times depend on the machine and its load.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
baseline=""
repeat=1
while [ $# -gt 0 ]; do
  case "$1" in
    --baseline) baseline="$2"; shift 2 ;;
    --repeat) repeat="$2"; shift 2 ;;
    *) echo "usage: $0 [--baseline OLD_DUALVD] [--repeat N]" >&2; exit 2 ;;
  esac
done
cargo build --release --locked -p dualvd >/dev/null
mkdir -p bench
BENCH_BASELINE="$baseline" BENCH_REPEAT="$repeat" BENCH_CPU="${BENCH_CPU:-0}" python3 - <<'EOF'
import json, os, statistics, subprocess, sys, tempfile, time

cpu = os.environ["BENCH_CPU"]
repeat = int(os.environ["BENCH_REPEAT"])
duration_s = 40.0
laws = ["pd", "computed-torque", "rise", "rise-adaptive", "rise-adaptive-torque"]
scenarios = ["nominal", "payload"]
fields = ["rms_exy_mm", "rms_etheta_deg", "energy_nm", "m_tp_hat_final", "i_tp_hat_final"]
binaries = [("current", "target/release/dualvd")]
if os.environ["BENCH_BASELINE"]:
    binaries.append(("baseline", os.environ["BENCH_BASELINE"]))
reference = json.load(open("bench/sim-results-4368e2e.json"))["runs"]

def run(binary, law, scenario, out):
    load = open("/proc/loadavg").read().split()[:3]
    cmd = ["taskset", "-c", cpu, binary, "simulate", "--law", law, "--scenario", scenario,
           "--gains", "soft", "--duration", str(duration_s), "--out", out]
    start = time.monotonic()
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.monotonic() - start
    err = child.stderr.read().decode()
    child.stderr.close()
    if status != 0:
        sys.exit(f"{' '.join(cmd)} failed: {err}")
    m = json.load(open(os.path.join(out, "metrics.json")))
    return {
        "wall_s": wall,
        "user_s": usage.ru_utime,
        "sys_s": usage.ru_stime,
        "loop_wall_s": m["wall_s"],
        "load_average_before": " ".join(load),
        "values": {f: m[f] for f in fields},
    }

def same(a, b):
    """Equal to 4 significant digits: within half a unit of the 4th digit."""
    return abs(a - b) <= 0.5e-4 * max(abs(a), abs(b)) or a == b

samples = {}  # (binary, law, scenario) -> [run]
with tempfile.TemporaryDirectory() as tmp:
    for r in range(repeat):
        for law in laws:
            for scenario in scenarios:
                # Alternate the binaries run by run so that both see the same load.
                order = binaries if r % 2 == 0 else binaries[::-1]
                for name, binary in order:
                    out = os.path.join(tmp, f"{name}-{law}-{scenario}-{r}")
                    samples.setdefault((name, law, scenario), []).append(
                        run(binary, law, scenario, out))

moved = []
exact = True
runs = []
for (name, law, scenario), rs in samples.items():
    for res in rs:
        ref = reference[f"{law}/{scenario}"]
        for f in fields:
            exact = exact and res["values"][f] == ref[f]
            if not same(res["values"][f], ref[f]):
                moved.append(f"{name} {law}/{scenario} {f}: {res['values'][f]!r} vs {ref[f]!r} (4368e2e)")
    med = lambda key: statistics.median(x[key] for x in rs)
    wall, user, loop = med("wall_s"), med("user_s"), med("loop_wall_s")
    runs.append({
        "binary": name, "law": law, "scenario": scenario, "rounds": len(rs),
        "wall_s": round(wall, 3), "user_s": round(user, 3), "sys_s": round(med("sys_s"), 3),
        "realtime_factor_cpu": round(duration_s / user, 1),
        "realtime_factor_wall": round(duration_s / wall, 1),
        "loop_realtime_factor": round(duration_s / loop, 1),
        "load_average_before": [x["load_average_before"] for x in rs],
    })

summary = {}
for name, _ in binaries:
    mine = [x for x in runs if x["binary"] == name]
    summary[name] = {
        "realtime_factor_cpu_min": min(x["realtime_factor_cpu"] for x in mine),
        "realtime_factor_cpu_max": max(x["realtime_factor_cpu"] for x in mine),
        "realtime_factor_wall_min": min(x["realtime_factor_wall"] for x in mine),
        "realtime_factor_wall_max": max(x["realtime_factor_wall"] for x in mine),
    }
doc = {
    "what": "dualvd simulate, 40 s at 10 kHz, every law x both scenarios, soft gains, telemetry.csv every 10 samples, "
            f"pinned with taskset -c {cpu}; times are whole processes (wall, getrusage user/sys), "
            "realtime_factor_cpu = 40 s / user CPU, realtime_factor_wall = 40 s / process wall, "
            "loop_realtime_factor = 40 s / the simulation loop's own wall time (metrics.json); medians over rounds",
    "host": " ".join(os.uname()[i] for i in (0, 2, 4)),
    "cores": os.cpu_count(),
    "binaries": {name: path for name, path in binaries},
    "results": moved or ("unchanged, bit for bit" if exact else "unchanged to 4 significant digits")
               + " (vs bench/sim-results-4368e2e.json)",
    "summary": summary,
    "runs": runs,
}
with open("bench/sim-speed.json", "w") as f:
    json.dump(doc, f, indent=2)
    f.write("\n")
print(json.dumps(summary, indent=2))
for x in runs:
    print(f"{x['binary']:8} {x['law']:21} {x['scenario']:8} wall {x['wall_s']:.3f} s  user {x['user_s']:.3f} s  "
          f"x{x['realtime_factor_cpu']:.1f} cpu  x{x['realtime_factor_wall']:.1f} wall  load {x['load_average_before'][0]}")
if moved:
    print("RESULTS MOVED:\n  " + "\n  ".join(moved))
    sys.exit(1)
print("results unchanged (" + ("bit for bit" if exact else "4 significant digits") + ", all runs)")
EOF
