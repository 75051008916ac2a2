#!/usr/bin/env bash
# Checks systemd/dualvd.service:
#   1. `systemd-analyze verify` passes with no diagnostics at all (it exits 0 on unknown
#      keys and only prints a warning, so any output counts as a failure here);
#   2. `systemd-analyze security --offline=yes` scores <= MAX_EXPOSURE (default 2.0), for
#      the unit alone and with systemd/dualvd.service.d/live-telemetry.conf merged in.
# Also checks that systemd/dualv.sysusers.conf creates the user (systemd-sysusers --root).
#
# verify refuses a unit whose ExecStart binary does not exist, and /usr/local/bin/dualvd
# is not installed on a build machine. So the unit is verified through a temporary copy
# whose ExecStart points at an executable in a temporary directory: the built binary
# (DUALVD_BIN, or target/release/dualvd if present) copied there, else a stub script.
# Everything else in the copy is byte-for-byte the shipped unit; security analyses the
# shipped file itself (it does not look at the binary).
#
# If systemd-analyze is missing, installs Debian's `systemd` package, which ships it
# (bookworm: /usr/bin/systemd-analyze is in `systemd`). Installing it in a container does
# not make it PID 1 or start anything: the package's postinst only sets up files, and
# `systemd-analyze verify/security --offline` run without a running manager.
#
# Usage: scripts/check-systemd.sh        (env: MAX_EXPOSURE=2.0, DUALVD_BIN=path)
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
unit="$here/systemd/dualvd.service"
sysusers="$here/systemd/dualv.sysusers.conf"
max="${MAX_EXPOSURE:-2.0}"

if ! command -v systemd-analyze >/dev/null 2>&1; then
    echo "systemd-analyze missing: installing Debian's systemd package (ships systemd-analyze)"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends systemd >/dev/null
fi
systemd-analyze --version | head -n1

tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT

# --- 1. verify -----------------------------------------------------------------------
bin="${DUALVD_BIN:-$here/target/release/dualvd}"
mkdir -p "$tmp/bin"
if [[ -x "$bin" ]]; then
    cp "$bin" "$tmp/bin/dualvd"
    echo "verify: ExecStart -> copy of $bin"
else
    printf '#!/bin/sh\nexit 0\n' >"$tmp/bin/dualvd"
    chmod +x "$tmp/bin/dualvd"
    echo "verify: ExecStart -> stub (no built binary at $bin)"
fi
grep -q '^ExecStart=/usr/local/bin/dualvd ' "$unit" || {
    echo "FAIL: ExecStart= is not /usr/local/bin/dualvd ..." >&2
    exit 1
}
sed "s#^ExecStart=/usr/local/bin/dualvd #ExecStart=$tmp/bin/dualvd #" "$unit" >"$tmp/dualvd.service"
if ! out="$(cd "$tmp" && systemd-analyze verify --man=no "$tmp/dualvd.service" 2>&1)"; then
    echo "FAIL: systemd-analyze verify:" >&2
    echo "$out" >&2
    exit 1
fi
if [[ -n "$out" ]]; then
    echo "FAIL: systemd-analyze verify printed diagnostics:" >&2
    echo "$out" >&2
    exit 1
fi
echo "verify: OK"

# --- 2. security score -----------------------------------------------------------------
sec="$(cd "$tmp" && systemd-analyze security --offline=yes --no-pager "$unit" 2>&1)" || true
line="$(grep -E 'Overall exposure level for' <<<"$sec" || true)"
score="$(sed -E 's/.*: *([0-9]+(\.[0-9]+)?).*/\1/' <<<"$line")"
if [[ -z "$line" || -z "$score" ]]; then
    echo "FAIL: no 'Overall exposure level' in systemd-analyze security output:" >&2
    echo "$sec" >&2
    exit 1
fi
echo "security: $line"
grep -E '^✗' <<<"$sec" | sed 's/^/  /' || true
if awk -v s="$score" -v m="$max" 'BEGIN { exit !(s + 0 <= m + 0) }'; then
    echo "security: exposure $score <= $max: OK"
else
    echo "FAIL: exposure $score > $max" >&2
    exit 1
fi

# --- 2b. the live-telemetry drop-in: the unit with it must verify and score <= max too.
# Later assignments of these list settings add to the earlier ones, so the unit followed
# by the drop-in's [Service] lines is the merged unit systemd would run.
dropin="$here/systemd/dualvd.service.d/live-telemetry.conf"
mkdir -p "$tmp/live"
grep -v -e '^\[Service\]' -e '^#' -e '^$' "$dropin" >"$tmp/live/dropin.lines"
# The drop-in's lines go at the end of [Service], i.e. just before [Install].
awk -v f="$tmp/live/dropin.lines" '/^\[Install\]/ { while ((getline l < f) > 0) print l } { print }' \
    "$tmp/dualvd.service" >"$tmp/live/dualvd.service"
grep -q "^IPAddressAllow=localhost" "$tmp/live/dualvd.service" || { echo "FAIL: drop-in not merged" >&2; exit 1; }
if ! out="$(cd "$tmp/live" && systemd-analyze verify --man=no "$tmp/live/dualvd.service" 2>&1)" || [[ -n "$out" ]]; then
    echo "FAIL: systemd-analyze verify of the unit with $dropin:" >&2
    echo "$out" >&2
    exit 1
fi
sec_live="$(cd "$tmp/live" && systemd-analyze security --offline=yes --no-pager "$tmp/live/dualvd.service" 2>&1)" || true
score_live="$(grep -E 'Overall exposure level for' <<<"$sec_live" | sed -E 's/.*: *([0-9]+(\.[0-9]+)?).*/\1/')"
if [[ -z "$score_live" ]]; then
    echo "FAIL: no exposure level for the unit with $dropin" >&2
    echo "$sec_live" >&2
    exit 1
fi
if awk -v s="$score_live" -v m="$max" 'BEGIN { exit !(s + 0 <= m + 0) }'; then
    echo "security with live-telemetry.conf: exposure $score_live <= $max: OK"
else
    echo "FAIL: exposure with live-telemetry.conf $score_live > $max" >&2
    grep -E '^✗' <<<"$sec_live" >&2 || true
    exit 1
fi

# --- 3. sysusers -----------------------------------------------------------------------
if command -v systemd-sysusers >/dev/null 2>&1; then
    mkdir -p "$tmp/root/etc/sysusers.d"
    cp "$sysusers" "$tmp/root/etc/sysusers.d/dualv.conf"
    systemd-sysusers --root="$tmp/root" >/dev/null 2>&1
    if grep -q '^dualv:' "$tmp/root/etc/passwd" && grep -q '^dualv:' "$tmp/root/etc/group"; then
        echo "sysusers: creates user and group dualv: OK"
    else
        echo "FAIL: $sysusers does not create user/group dualv" >&2
        exit 1
    fi
fi

echo "check-systemd: all OK (exposure $score; with the live-telemetry drop-in $score_live)"
