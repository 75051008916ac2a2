#!/usr/bin/env bash
# Real-time latency of this host (cyclictest) and of dualvd, back to back, into
# bench/rt-latency.json: p50 / p99 / p99.9 / max of both, the ratio of the p99.9s, and
# dualvd's peak RSS (VmHWM from /proc/PID/status, polled while it runs).
#
#   scripts/bench-rt.sh [--] [DUALVD COMMAND...]
#   DUALVD_CMD="target/release/dualvd run --drive mock --duration 60 --out /tmp/x" scripts/bench-rt.sh
#
# 1. cyclictest -m -p80 -i100 -l 600000 -h 2000 -q: one SCHED_FIFO 80 thread, memory locked,
#    100 µs interval (10 kHz), 600 000 loops = 60 s, 1 µs histogram up to 2 ms. Installs
#    Debian's rt-tests if cyclictest is missing. CYCLICTEST_LOOPS overrides -l (quick checks).
# 2. The dualvd command (arguments, or $DUALVD_CMD), e.g.
#    target/release/dualvd run --drive mock --duration 60 --out <dir>
#    Its wake-up latency comes from <dir>/rt-stats.json (the directory after --out, or
#    $DUALVD_OUT). It gets DUALVD_TIMEOUT s (default 90) before a SIGTERM (controlled stop),
#    then 15 s more before SIGKILL. Without a command, only the cyclictest half runs and
#    the dualvd entries are null.
#
# Percentiles are read from 1 µs histograms as the upper edge of the bin holding the rank,
# capped by the exact maximum (the same rule as dualvd's own histogram); ranks beyond
# cyclictest's 2 ms histogram report its maximum. Must run as root (or with
# CAP_SYS_NICE + CAP_IPC_LOCK) for the numbers to mean anything.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out_json="${OUT_JSON:-$here/bench/rt-latency.json}"
loops="${CYCLICTEST_LOOPS:-600000}"
timeout_s="${DUALVD_TIMEOUT:-90}"

[[ "${1:-}" == "--" ]] && shift
if [[ $# -gt 0 ]]; then
    dualvd_cmd=("$@")
elif [[ -n "${DUALVD_CMD:-}" ]]; then
    read -r -a dualvd_cmd <<<"$DUALVD_CMD"
else
    dualvd_cmd=()
fi

if ! command -v cyclictest >/dev/null 2>&1; then
    echo "cyclictest missing: installing rt-tests"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends rt-tests >/dev/null
fi
command -v python3 >/dev/null || { echo "python3 needed to write the JSON" >&2; exit 1; }

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
mkdir -p "$(dirname "$out_json")"

# --- 1. cyclictest ------------------------------------------------------------------------
ct_cmd=(cyclictest -m -p80 -i100 -l "$loops" -h 2000 -q)
echo "running: ${ct_cmd[*]}  (~$((loops / 10000)) s)"
"${ct_cmd[@]}" >"$tmp/cyclictest.txt"

# --- 2. dualvd ----------------------------------------------------------------------------
dualvd_status=skipped
dualvd_out=""
hwm_kib=""
if [[ ${#dualvd_cmd[@]} -gt 0 ]]; then
    dualvd_out="${DUALVD_OUT:-}"
    for ((i = 0; i < ${#dualvd_cmd[@]}; i++)); do
        if [[ "${dualvd_cmd[$i]}" == "--out" && $((i + 1)) -lt ${#dualvd_cmd[@]} ]]; then
            dualvd_out="${dualvd_cmd[$((i + 1))]}"
        elif [[ "${dualvd_cmd[$i]}" == --out=* ]]; then
            dualvd_out="${dualvd_cmd[$i]#--out=}"
        fi
    done
    echo "running: ${dualvd_cmd[*]}"
    "${dualvd_cmd[@]}" >"$tmp/dualvd.stdout" 2>"$tmp/dualvd.stderr" &
    pid=$!
    start=$SECONDS
    sent_term=0
    while kill -0 "$pid" 2>/dev/null; do
        v="$(awk '/^VmHWM:/ { print $2 }' "/proc/$pid/status" 2>/dev/null || true)"
        [[ -n "$v" ]] && hwm_kib="$v"
        el=$((SECONDS - start))
        if [[ $sent_term -eq 0 && $el -ge $timeout_s ]]; then
            echo "dualvd still running after ${timeout_s} s: SIGTERM"
            kill -TERM "$pid" 2>/dev/null || true
            sent_term=1
        elif [[ $sent_term -eq 1 && $el -ge $((timeout_s + 15)) ]]; then
            echo "dualvd ignored SIGTERM: SIGKILL"
            kill -KILL "$pid" 2>/dev/null || true
        fi
        sleep 0.2
    done
    if wait "$pid"; then dualvd_status=ok; else dualvd_status="exit $?"; fi
    echo "dualvd: $dualvd_status"
    tail -n 5 "$tmp/dualvd.stderr" || true
fi

# --- 3. JSON --------------------------------------------------------------------------------
python3 - "$tmp/cyclictest.txt" "$out_json" "${ct_cmd[*]}" "${dualvd_cmd[*]:-}" \
    "$dualvd_status" "$dualvd_out" "$hwm_kib" <<'PY'
import json, math, os, platform, sys, time

ct_path, out_json, ct_cmd, dv_cmd, dv_status, dv_out, hwm = sys.argv[1:8]

def from_histogram(bins, overflow, max_us):
    n = sum(bins.values()) + overflow
    def q(p):
        rank = max(1, min(n, math.ceil(p * n)))
        cum = 0
        for v in sorted(bins):
            cum += bins[v]
            if cum >= rank:
                return float(min(v + 1, max_us))
        return float(max_us)
    return n, q

bins, stats = {}, {}
for line in open(ct_path):
    line = line.strip()
    if not line:
        continue
    if line.startswith("#"):
        if ":" in line:
            k, v = line[1:].split(":", 1)
            stats[k.strip()] = v.split()
        continue
    parts = line.split()
    if len(parts) >= 2 and parts[0].isdigit():
        c = int(parts[1])
        if c:
            bins[int(parts[0])] = c

def stat(name):
    v = stats.get(name)
    return int(v[0]) if v and v[0].lstrip("-").isdigit() else None

max_us = stat("Max Latencies")
overflow = stat("Histogram Overflows") or 0
n, q = from_histogram(bins, overflow, max_us if max_us is not None else 0)
cyclictest = {
    "command": ct_cmd,
    "samples": n,
    "p50": q(0.50), "p99": q(0.99), "p999": q(0.999),
    "max": float(max_us) if max_us is not None else None,
    "min": stat("Min Latencies"),
    "avg": stat("Avg Latencies"),
    "histogram_overflows": overflow,
}

dualvd = None
if dv_cmd:
    dualvd = {"command": dv_cmd, "status": dv_status, "peak_rss_kib": int(hwm) if hwm else None}
    stats_path = os.path.join(dv_out, "rt-stats.json") if dv_out else ""
    if stats_path and os.path.exists(stats_path):
        s = json.load(open(stats_path))
        w = s.get("wake_latency_us", {})
        dualvd.update({
            "rt_stats": stats_path,
            "samples": s.get("cycles"),
            "p50": w.get("p50"), "p99": w.get("p99"), "p999": w.get("p999"), "max": w.get("max"),
            "compute_us": s.get("compute_us"),
            "overruns": s.get("overruns"),
            "telemetry_dropped": s.get("telemetry_dropped"),
            "realtime": s.get("realtime"),
            "priority": s.get("priority"),
        })
    else:
        dualvd["error"] = f"no rt-stats.json (looked in {dv_out or '<no --out given>'})"

ratio = None
if dualvd and dualvd.get("p999") and cyclictest["p999"]:
    ratio = round(dualvd["p999"] / cyclictest["p999"], 3)

u = platform.uname()
doc = {
    "generated": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    "host": {
        "kernel": u.release, "version": u.version, "machine": u.machine,
        "cpus": os.cpu_count(),
        "loadavg_after": open("/proc/loadavg").read().split()[:3],
        "preempt_rt": os.path.exists("/sys/kernel/realtime"),
    },
    "units": "microseconds (wake-up latency: actual wake-up - deadline)",
    "cyclictest": cyclictest,
    "dualvd": dualvd,
    "ratio_p999_dualvd_over_cyclictest": ratio,
}
with open(out_json + ".tmp", "w") as f:
    json.dump(doc, f, indent=2)
    f.write("\n")
os.replace(out_json + ".tmp", out_json)

def row(name, d):
    if not d or d.get("p50") is None:
        return f"{name:<12} (not run)"
    return f"{name:<12} {d['p50']:>8} {d['p99']:>8} {d['p999']:>8} {d['max']:>8}"
print(f"{'':<12} {'p50':>8} {'p99':>8} {'p99.9':>8} {'max':>8}   (µs)")
print(row("cyclictest", cyclictest))
print(row("dualvd", dualvd))
print(f"p99.9 ratio dualvd/cyclictest: {ratio}")
print(f"wrote {out_json}")
PY
