#!/usr/bin/env bash
# Speed of the full offline closed loop (law + rigid-body plant + reference + criteria +
# telemetry.csv), and whether its results are still those of the reference code.
# Writes bench/sim-speed.json and bench/sim-equivalence.json.
#
# 1. Speed: `dualvd simulate` for 40 s at 10 kHz, every law x both scenarios, soft gains,
#    one seed, pinned to one core (taskset -c $BENCH_CPU, default 0). Per run: the
#    process's wall time and user/system CPU time (getrusage of the child), the real-time
#    factor on user CPU time and on wall time, the loop's own factor (metrics.json) and
#    the load average before the run. The machine may be shared: the CPU-time factor is
#    the one that load moves least; both are reported, with the load beside each.
# 2. Equivalence (docs/simulation.md, "Speed"): every law x scenario with --seeds 8
#    (BENCH_SEEDS), every criterion's mean against bench/sim-results-539ff3f.json (the
#    code before the speed work): RISE laws within 2 combined standard errors, pd and
#    computed-torque within 1e-6 relative (scripts/sim-equivalence.py). Exits non-zero
#    when anything is not equivalent.
# 3. With --criterion: `cargo bench -p dualv-lab --bench offline_step` (the whole offline
#    step against the control step, one criterion run); the ratio goes into sim-speed.json.
#
#   scripts/bench-sim.sh                      # the current build
#   scripts/bench-sim.sh --baseline OLD_BIN   # also OLD_BIN, alternating run by run
#   scripts/bench-sim.sh --repeat 3           # 3 rounds (median reported per run)
#   scripts/bench-sim.sh --no-equivalence     # speed only
#   scripts/bench-sim.sh --criterion          # also the per-period criterion benchmark
# A benchmark, not a test: the times depend on the machine and its load.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
baseline=""
repeat=1
equivalence=1
criterion=0
while [ $# -gt 0 ]; do
  case "$1" in
    --baseline) baseline="$2"; shift 2 ;;
    --repeat) repeat="$2"; shift 2 ;;
    --no-equivalence) equivalence=0; shift ;;
    --criterion) criterion=1; shift ;;
    *) echo "usage: $0 [--baseline OLD_DUALVD] [--repeat N] [--no-equivalence] [--criterion]" >&2; exit 2 ;;
  esac
done
reference=bench/sim-results-539ff3f.json
cargo build --release --locked -p dualvd >/dev/null
mkdir -p bench
criterion_json=""
if [ "$criterion" = 1 ]; then
  load=$(cut -d' ' -f1-3 /proc/loadavg)
  taskset -c "${BENCH_CPU:-0}" cargo bench --locked -p dualv-lab --bench offline_step >/dev/null
  criterion_json=$(python3 - "$load" <<'EOF'
import json, sys
est = lambda name: json.load(open(f"target/criterion/offline/{name}/new/estimates.json"))["median"]["point_estimate"]
out = {"load_average_before": sys.argv[1], "period_us": 100.0}
for law in ["rise", "rise-adaptive-torque"]:
    control, offline = est(f"control_step/{law}"), est(f"offline_step/{law}")
    out[law] = {"control_step_ns": round(control, 1), "offline_step_ns": round(offline, 1),
                "offline_over_control": round(offline / control, 2),
                "offline_realtime_factor": round(100_000.0 / offline, 1)}
print(json.dumps(out))
EOF
)
fi
BENCH_BASELINE="$baseline" BENCH_REPEAT="$repeat" BENCH_CPU="${BENCH_CPU:-0}" \
BENCH_CRITERION="$criterion_json" python3 - <<'EOF'
import json, os, statistics, subprocess, sys, tempfile, time

cpu = os.environ["BENCH_CPU"]
repeat = int(os.environ["BENCH_REPEAT"])
duration_s = 40.0
laws = ["pd", "computed-torque", "rise", "rise-adaptive", "rise-adaptive-torque"]
scenarios = ["nominal", "payload"]
binaries = [("current", "target/release/dualvd")]
if os.environ["BENCH_BASELINE"]:
    binaries.append(("baseline", os.environ["BENCH_BASELINE"]))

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
    }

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

runs = []
for (name, law, scenario), rs in samples.items():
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
    "what": "dualvd simulate, 40 s at 10 kHz, every law x both scenarios, soft gains, one seed, telemetry.csv every 10 samples, "
            f"pinned with taskset -c {cpu}; times are whole processes (wall, getrusage user/sys), "
            "realtime_factor_cpu = 40 s / user CPU, realtime_factor_wall = 40 s / process wall, "
            "loop_realtime_factor = 40 s / the simulation loop's own wall time (metrics.json); medians over rounds; "
            "results: bench/sim-equivalence.json",
    "host": " ".join(os.uname()[i] for i in (0, 2, 4)),
    "cores": os.cpu_count(),
    "binaries": {name: path for name, path in binaries},
    "summary": summary,
    "runs": runs,
}
if os.environ["BENCH_CRITERION"]:
    doc["criterion_offline_step"] = json.loads(os.environ["BENCH_CRITERION"])
with open("bench/sim-speed.json", "w") as f:
    json.dump(doc, f, indent=2)
    f.write("\n")
print(json.dumps(summary, indent=2))
if "criterion_offline_step" in doc:
    print(json.dumps(doc["criterion_offline_step"], indent=2))
for x in runs:
    print(f"{x['binary']:8} {x['law']:21} {x['scenario']:8} wall {x['wall_s']:.3f} s  user {x['user_s']:.3f} s  "
          f"x{x['realtime_factor_cpu']:.1f} cpu  x{x['realtime_factor_wall']:.1f} wall  load {x['load_average_before'][0]}")
EOF
if [ "$equivalence" = 1 ]; then
  seeds="${BENCH_SEEDS:-8}"
  current=$(mktemp)
  trap 'rm -f "$current"' EXIT
  echo "equivalence: every law x scenario, $seeds seeds of 40 s, against $reference" >&2
  python3 scripts/sim-equivalence.py run target/release/dualvd --out "$current" --seeds "$seeds" \
    --commit "$(git rev-parse --short HEAD)$(git diff --quiet HEAD || echo +changes)"
  python3 scripts/sim-equivalence.py compare "$current" "$reference" --table bench/sim-equivalence.json
fi
