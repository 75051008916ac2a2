#!/usr/bin/env bash
# Real-time factor of the full offline closed loop (law + plant + telemetry) for a 40 s
# run at 10 kHz, each law, scenario 2, soft gains. Writes bench/sim-speed.json.
# A benchmark, not a test: the numbers depend on the machine and its load.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
cargo build --release --locked -p dualvd >/dev/null
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
mkdir -p bench
{
  printf '{\n  "what": "dualvd simulate, 40 s at 10 kHz, payload scenario, soft gains, telemetry every 10 samples",\n'
  printf '  "host": "%s",\n  "load_average_before": "%s",\n  "runs": [\n' "$(uname -srm)" "$(cut -d' ' -f1-3 /proc/loadavg)"
  first=1
  for law in pd computed-torque rise rise-adaptive rise-adaptive-torque; do
    taskset -c 0 target/release/dualvd simulate --law "$law" --scenario payload --gains soft --duration 40 --out "$out/$law" >/dev/null 2>&1
    rtf=$(python3 -c "import json;m=json.load(open('$out/$law/metrics.json'));print('%.1f, \"wall_s\": %.3f' % (m['realtime_factor'], m['wall_s']))")
    [ $first -eq 1 ] || printf ',\n'
    first=0
    printf '    {"law": "%s", "realtime_factor": %s}' "$law" "$rtf"
  done
  printf '\n  ]\n}\n'
} > bench/sim-speed.json
cat bench/sim-speed.json
