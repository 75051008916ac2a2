#!/usr/bin/env bash
# The live Foxglove WebSocket stream against an independent client written from the public
# protocol spec (tests/interop/foxglove_ws_client.py, on the `websockets` package), during a
# mock `dualvd run` with [telemetry.live] enabled on a free loopback port:
#   - every channel received, each message equal to the telemetry.csv row of its cycle,
#     ~rate_hz messages per channel and second, serverInfo / advertise as the spec says,
#     a read-only warning for a setParameters request, a close frame at the end;
#   - a client that subscribes and never reads, and one that resets its connection mid-run:
#     the run still exits 0 without a fault, the drops are counted in rt-stats.json for the
#     slow client alone;
#   - max_clients + 1 is refused (HTTP 503), a client without the subprotocol too (400).
#
#   scripts/interop-live.sh --bin target/release/dualvd [--no-rt] [--duration S]
#
# Real-time mode by default (run as root); --no-rt for an unprivileged try.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

bin=""
extra=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --bin) bin="$2"; shift 2 ;;
        --bin=*) bin="${1#--bin=}"; shift ;;
        --no-rt) extra+=(--no-rt); shift ;;
        --duration) extra+=(--duration "$2"); shift 2 ;;
        *) echo "usage: $0 --bin PATH [--no-rt] [--duration S]" >&2; exit 2 ;;
    esac
done
[[ -n "$bin" && -x "$bin" ]] || { echo "interop-live: --bin PATH (an executable dualvd) is required" >&2; exit 2; }

python="$(scripts/interop-venv.sh)"
work="$(mktemp -d /tmp/dualv-interop-live.XXXXXX)"
status=0
"$python" tests/interop/check_live.py --bin "$bin" --python "$python" --work "$work" "${extra[@]}" || status=$?
if [[ $status -eq 0 ]]; then
    rm -rf -- "$work"
    echo "interop-live: passed"
else
    echo "interop-live: FAILED (kept $work)" >&2
fi
exit "$status"
