#!/usr/bin/env bash
# Interoperability tests: dualvd's files and its live stream read by third-party
# code only — the MCAP project's Python reader with jsonschema (scripts/interop-venv.sh),
# never dualvd's own reader.
#
#   scripts/interop-tests.sh --bin target/release/dualvd [--keep]
#
# Stages: a short mock `dualvd run` (telemetry.mcap beside telemetry.csv), a `serve`
# experiment commanded with `dualvd ctl`, a
# `simulate --mcap`, an export round trip (mcap -> csv equal to the original CSV byte for
# byte; csv -> mcap read by Python), each MCAP checked by tests/interop/check_mcap.py
# against its CSV, and the live stream (scripts/interop-live.sh). Prints one line per stage and `interop: N passed, M failed`; exits 1 if
# any stage failed.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bin=""
keep=0
while [ $# -gt 0 ]; do
    case "$1" in
        --bin) bin="${2:?--bin needs a path}"; shift 2 ;;
        --keep) keep=1; shift ;;
        -h|--help) sed -n '2,12p' "$0"; exit 0 ;;
        *) echo "interop-tests.sh: unknown argument $1 (see --help)" >&2; exit 2 ;;
    esac
done
if [ -z "$bin" ] || [ ! -x "$bin" ]; then
    echo "interop-tests.sh: --bin PATH to a built dualvd is required (got '${bin}')" >&2
    exit 2
fi
bin="$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")"

py="$(scripts/interop-venv.sh)"
check="tests/interop/check_mcap.py"
work="$(mktemp -d "${TMPDIR:-/tmp}/dualv-interop.XXXXXX")"
cleanup() {
    if [ "$keep" = 1 ]; then echo "interop: files kept in $work"; else rm -rf -- "$work"; fi
}
trap cleanup EXIT

passed=0
failed=0
failures=()
# stage NAME COMMAND...: runs it with its output in $work/NAME.log.
stage() {
    local name="$1"; shift
    local t0=$SECONDS
    if "$@" >"$work/$name.log" 2>&1; then
        passed=$((passed + 1))
        printf 'PASS %-28s %3ds  %s\n' "$name" $((SECONDS - t0)) "$(grep -h '^check_mcap:' "$work/$name.log" | tail -1 | cut -c1-110)"
    else
        failed=$((failed + 1))
        failures+=("$name")
        printf 'FAIL %-28s %3ds  (log: %s)\n' "$name" $((SECONDS - t0)) "$work/$name.log"
        tail -n 15 "$work/$name.log" | sed 's/^/    /'
    fi
}

# --- MCAP files -------------------------------------------------------------------------
run_mock() {
    "$bin" run --drive mock --no-rt --duration 1 --out "$work/run"
    test -f "$work/run/telemetry.csv"
    test -f "$work/run/telemetry.mcap"
    test ! -e "$work/run/.telemetry.mcap.partial"
    "$py" "$check" "$work/run/telemetry.mcap" --csv "$work/run/telemetry.csv" --source run
}
simulate_mcap() {
    "$bin" simulate --duration 1 --mcap --out "$work/sim"
    "$py" "$check" "$work/sim/telemetry.mcap" --csv "$work/sim/telemetry.csv" --source simulate
}
export_mcap_to_csv() {
    mkdir -p "$work/export"
    "$bin" export "$work/run/telemetry.mcap" --csv -o "$work/export/back.csv"
    cmp "$work/run/telemetry.csv" "$work/export/back.csv"
    echo "check_mcap: mcap -> csv is telemetry.csv byte for byte ($(wc -l <"$work/export/back.csv") lines)"
}
export_csv_to_mcap() {
    mkdir -p "$work/export"
    "$bin" export "$work/run/telemetry.csv" --mcap -o "$work/export/from-csv.mcap"
    "$py" "$check" "$work/export/from-csv.mcap" --csv "$work/run/telemetry.csv" --source csv-export
}
export_refuses_bad_input() {
    mkdir -p "$work/export"
    head -c 4096 "$work/run/telemetry.mcap" >"$work/export/cut.mcap"
    if "$bin" export "$work/export/cut.mcap" --csv -o "$work/export/cut.csv" 2>"$work/export/cut.err"; then
        echo "a truncated MCAP file was converted"; return 1
    fi
    grep -q "cut.mcap" "$work/export/cut.err"
    test ! -e "$work/export/cut.csv"
    echo "check_mcap: truncated input refused: $(cat "$work/export/cut.err")"
}

# A `serve` experiment on the mock, commanded through `dualvd ctl` as an operator would:
# its folder's telemetry.mcap, read by Python against its telemetry.csv.
serve_experiment() {
    local sock="$work/serve.sock" state="$work/serve-state" pid dir i
    "$bin" serve --drive mock --no-rt --socket "$sock" --state-dir "$state" &
    pid=$!
    for i in $(seq 1 100); do [ -S "$sock" ] && break; sleep 0.2; done
    [ -S "$sock" ] || { echo "serve did not open $sock"; kill "$pid"; return 1; }
    "$bin" ctl --socket "$sock" enable
    "$bin" ctl --socket "$sock" run --law rise --gains soft --cycles 1
    for i in $(seq 1 300); do
        "$bin" ctl --json --socket "$sock" runs | grep -q '"complete": *true' && break
        sleep 0.5
    done
    "$bin" ctl --socket "$sock" disable || true
    kill -TERM "$pid"; wait "$pid" || true
    dir="$(ls -d "$state"/runs/*/ | head -n 1)"
    test -f "$dir/telemetry.mcap" || { echo "no telemetry.mcap in $dir"; ls -la "$dir"; return 1; }
    "$py" "$check" "$dir/telemetry.mcap" --csv "$dir/telemetry.csv" --source serve
}

stage run-mock-mcap run_mock
stage serve-experiment-mcap serve_experiment
stage simulate-mcap simulate_mcap
stage export-mcap-to-csv export_mcap_to_csv
stage export-csv-to-mcap export_csv_to_mcap
stage export-refuses-truncated export_refuses_bad_input

# --- Live stream (Foxglove WebSocket) ------------------------------------------------------
# scripts/interop-live.sh: a mock `dualvd run` with [telemetry.live] on, subscribed to by
# tests/interop/foxglove_ws_client.py (written from the protocol's public spec), plus a
# client that never reads, one that resets mid-run, and the refusals.
live_stream() {
    scripts/interop-live.sh --bin "$bin"
}
stage live-stream live_stream

echo "interop: $passed passed, $failed failed"
if [ "$failed" -gt 0 ]; then
    echo "interop: failed stages: ${failures[*]}"
    exit 1
fi
