#!/usr/bin/env bash
# End-to-end checks of systemd/dualvd.service under a real systemd as PID 1.
# Runs as root inside the throw-away VM of scripts/systemd-vm.sh (never on a host:
# it installs into /usr/local, /etc and /usr/lib/sysusers.d, and kills the daemon):
#   scripts/systemd-vm.sh --with target/x86_64-unknown-linux-musl/release/dualvd
#
# Each check is a function check_NAME that prints one line
#   DUALV-CHECK PASS NAME: what was seen      or      DUALV-CHECK FAIL NAME: why
# (plus any detail lines before it) and returns 0 or 1. CHECKS below lists them in
# order; each runs in a subshell (a check cannot end the script), and one that needs
# an earlier check says so with `requires` and fails loudly, never skips. The exit
# status is the number of failed checks.
#
# The unit's ExecStart is `dualvd serve` (the service: Idle with torque off at start,
# commanded through /run/dualv/control.sock by `dualvd ctl`). The test adds a drop-in
# that keeps the shipped command line with `--drive mock` (the simulated robot) and a
# copy of the configuration at the VM's control rate (below). The robot is commanded
# only by `operator`, a member of group dualv, through `dualvd ctl`, as a lab would.
set -uo pipefail

PAYLOAD=${DUALV_VM_PAYLOAD:-/opt/dualv-vm}
SRC=${DUALV_VM_REPO:-$PAYLOAD/repo}
UNIT=dualvd.service
BIN=/usr/local/bin/dualvd
STATE_DIR=/var/lib/dualv
# `StateDirectory=dualv dualv/run`: the second one is the one-shot `run`'s folder.
OUT_DIR=$STATE_DIR/run
MAX_EXPOSURE=${MAX_EXPOSURE:-2.0}
# The guest CPU is emulated (TCG): a control step costs 150-200 µs there instead of
# 3 µs, and the guest executes only about 1 500 cycles/s of the shipped 10 kHz loop (the
# rest are skipped overruns). The mock's plant advances per executed cycle, and so does
# everything timed on it: a move, a run (one trajectory cycle is 6.4 s), the brake and
# the torque ramp of a stop (stop_ramp_s = 0.5 s each), and since `serve`, the daemon's
# own stop timeout too (it counts cycles on the mock, in the same time base as the
# ramp, so a slow guest no longer ends a stop in "stop-timeout"; the earlier failures
# of this check came from a wall-clock stop timeout). What a slow guest still costs is
# time: at 10 kHz every simulated second takes about 7 s of wall time, so a one-cycle
# experiment would take about a minute instead of 8 s, a stop about 7 s of systemd's
# TimeoutStopSec=20s, and the control thread would keep one of the two vCPUs busy. The
# drop-in therefore points --config at a copy of the shipped configuration with only
# control.rate_hz changed to this rate, for speed. At 500 Hz a period's work fits with a
# wide margin (compute p50 108 µs, p99 343 µs in the VM); what the guest still loses is
# the host's: on the 2-core dev host at load 5 its vCPUs were descheduled for up to
# 166 ms (wake-up p99) and it executed 237 of the 500 cycles/s, so a one-cycle
# experiment took 15-20 s. The selected gain set, soft, is stable at 500 Hz (dualvd
# checks it at start, and `run` checks it again). "shipped" keeps the shipped
# configuration.
VM_RATE_HZ=${DUALV_VM_RATE_HZ:-500}
VM_CONFIG=/etc/dualv/vm-test.toml
# STATUS= of the supervisor: "<state> (cycle N)" (rt/supervisor.rs), the states of
# `serve` (serve/plan.rs, Mode::as_str).
STATE_RE='(idle|holding|moving|running|stopping|fault)'
SOCKET=/run/dualv/control.sock
RUNS_DIR=$STATE_DIR/runs
# Trajectory cycles of the experiments that are interrupted (by the watchdog kill and by
# the stop): long enough to be still running when the test acts (6.4 s per cycle).
LONG_RUN_CYCLES=3
MEMBER=operator  # added to group dualv by check_install
OUTSIDER=outsider
RESULTS=/run/dualv-checks  # NAME.pass for each check that passed

CHECKS=(
    install
    enable
    vcan_modules
    start_ready
    status_text
    journal
    ctl_member
    ctl_outsider
    experiment
    watchdog_restart
    restart_idle
    controlled_stop
    idle_log
    security
    state_dir_access
    no_spurious_watchdog
    live_telemetry
)

# ------------------------------------------------------------------ helpers
say() { printf '%s\n' "$*"; }
pass() { say "DUALV-CHECK PASS $CHECK: $*"; return 0; }
fail() { say "DUALV-CHECK FAIL $CHECK: $*"; return 1; }
# Fails the current check unless check NAME passed earlier.
requires() {
    local n
    for n in "$@"; do
        [[ -f $RESULTS/$n.pass ]] || { fail "needs check '$n', which did not pass"; return 1; }
    done
}
# `... | has PATTERN`: like grep -q, but reads all its input. (With pipefail, grep -q
# exiting at the first match makes the writer die of SIGPIPE and the pipe "fail".)
has() { grep "$@" >/dev/null; }
# One property of the unit, e.g. `prop ActiveState`.
prop() { systemctl show -P "$1" "$UNIT"; }
now_s() { cut -d' ' -f1 /proc/uptime; }
monotonic_us() { local u; u=$(now_s); printf '%s\n' "$(( ${u%.*} * 1000000 + 10#${u#*.} * 10000 ))"; }
# wait_until SECS CMD...: polls CMD every 0.1 s until it succeeds; fails after SECS.
wait_until() {
    local limit=$1 t0
    shift
    t0=$SECONDS
    until "$@"; do
        ((SECONDS - t0 < limit)) || return 1
        sleep 0.1
    done
}
# journal_cursor [MATCHES]: the cursor of the last entry matching MATCHES (e.g. -u
# UNIT), to read only what comes after it with the same MATCHES. Take it with the
# matches you read with: journalctl 252 given --after-cursor of an entry that the
# matches exclude showed nothing new at all (seen here with -u).
journal_cursor() { journalctl -q -n 1 -o export "$@" 2>/dev/null | sed -n 's/^__CURSOR=//p'; }
# journal_after CURSOR [journalctl args]: the messages after CURSOR (of this boot if
# CURSOR is empty); a later -o FORMAT in the args wins over -o cat.
journal_after() {
    local c=$1
    shift
    if [[ -n $c ]]; then journalctl -q --no-pager -o cat --after-cursor="$c" "$@"; else journalctl -q --no-pager -o cat -b "$@"; fi
}
# wait_journal SECS CURSOR ERE [journalctl args]: until a message after CURSOR matches.
wait_journal() {
    local limit=$1 c=$2 re=$3
    shift 3
    wait_until "$limit" _journal_has "$c" "$re" "$@"
}
_journal_has() { local c=$1 re=$2; shift 2; journal_after "$c" "$@" | has -E -- "$re"; }
# as_user USER CMD...: runs CMD as USER with that user's groups, nothing else.
as_user() {
    local u=$1
    shift
    setpriv --reuid="$u" --regid="$u" --init-groups --inh-caps=-all -- "$@"
}
# load_props NAME...: several properties in one systemctl call, into P[NAME].
declare -A P
# (systemctl prints them in its own order, as NAME=VALUE lines.)
load_props() {
    local line
    P=()
    while IFS= read -r line; do P[${line%%=*}]=${line#*=}; done < <(systemctl show "${@/#/-p}" "$UNIT")
}
is_active() { [[ $(prop ActiveState) == active ]]; }
# ctl ARGS...: `dualvd ctl --json ARGS` as the member of dualv; the reply line in CTL,
# the exit status returned (0 done, 2 refused, 1 no daemon), stderr in CTL_ERR.
CTL='' CTL_ERR=''
# (Every fork and exec costs tens of ms under TCG: no mktemp, cat or rm here.)
ctl() {
    local rc
    CTL=$(as_user "$MEMBER" "$BIN" ctl --json "$@" 2>"$RESULTS/ctl.err")
    rc=$?
    CTL_ERR=$(<"$RESULTS/ctl.err")
    return "$rc"
}
# jget KEY JSON: the value of "KEY" in one line of serde_json's compact output: a string
# (without its quotes), a number, true/false/null or a flat array; an object gives its
# first member, so test objects only against null. The image has no jq: KEY must occur
# once in the line (bash's own regex: no fork of grep in every poll). In a status reply
# these do: state, phase, fault, pose, desired_pose, torque_nm, experiment, name,
# elapsed_s, shutting_down; in a run reply: experiment, path, state, taken_at_cycle.
jget() {
    local re="\"$1\":(\"[^\"]*\"|\\[[^]]*\\]|[^,}]*)" v
    [[ $2 =~ $re ]] || return 1
    v=${BASH_REMATCH[1]}
    v=${v#\"}
    printf '%s\n' "${v%\"}"
}
# zero_torque JSON: every component of the status's torque_nm is 0. (Bash only, no
# awk: this runs in every status sample.)
zero_torque() {
    local t x
    local -a a
    t=$(jget torque_nm "$1") || return 1
    t=${t#[}
    IFS=, read -r -a a <<<"${t%]}"
    ((${#a[@]} == 4)) || return 1
    for x in "${a[@]}"; do [[ $x =~ ^-?0(\.0*)?([eE][-+]?[0-9]+)?$ ]] || return 1; done
}
# status_json: `ctl status` as the member, into CTL (fails if ctl does).
status_json() { ctl status; }
# start_run CYCLES: from Idle or Holding, `ctl enable` then `ctl run --cycles CYCLES`;
# RUN_NAME, RUN_PATH of the experiment, ENABLE_CYCLE the period that took the enable
# (empty if it was holding already); waits until it has run 1 s.
RUN_NAME='' RUN_PATH='' ENABLE_CYCLE=''
start_run() {
    status_json || { say "  ctl status failed: $CTL_ERR"; return 1; }
    ENABLE_CYCLE=''
    if [[ $(jget state "$CTL") == idle ]]; then
        ctl enable || { say "  ctl enable failed (exit $?): $CTL $CTL_ERR"; return 1; }
        ENABLE_CYCLE=$(jget taken_at_cycle "$CTL")
    fi
    ctl run --cycles "$1" || { say "  ctl run failed (exit $?): $CTL $CTL_ERR"; return 1; }
    RUN_NAME=$(jget experiment "$CTL") RUN_PATH=$(jget path "$CTL")
    [[ -n $RUN_NAME && $RUN_PATH == "$RUNS_DIR/$RUN_NAME" ]] || { say "  the run reply names no folder under $RUNS_DIR: $CTL"; return 1; }
    _ran_1s() { status_json && [[ $(jget state "$CTL") == running ]] && awk -v e="$(jget elapsed_s "$CTL")" 'BEGIN { exit !(e + 0 >= 1.0) }'; }
    wait_until 60 _ran_1s || { say "  the experiment did not run for 1 s: $CTL"; return 1; }
}
# csv_summary CSV: "ROWS_IN_STOPPING LAST_STATE MAX_ABS_TORQUE_OF_THE_LAST_ROW" of a
# telemetry.csv (states: 5 Stopping, 8 Idle; docs/service.md).
csv_summary() {
    awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) { if ($i == "state") c = i; if ($i ~ /^tau[1-4]_nm$/) t[$i] = i } next }
        c { if ($c == 5) n++; last = $c; m = 0; for (k in t) { v = $t[k] < 0 ? -$t[k] : $t[k]; if (v > m) m = v } }
        END { printf "%d %s %g\n", n, last, m }' "$1"
}
# Seconds, from a monotonic µs difference.
us_to_s() { printf '%d.%03d' "$(($1 / 1000000))" "$((($1 % 1000000) / 1000))"; }

# The test's drop-in: the shipped ExecStart (`dualvd serve ...`) with the mock drive, so
# the robot is the simulated plant whatever the configuration names (`serve` has no
# --duration: it runs until stopped), and --config at the VM's rate.
make_dropin() {
    local exec
    exec=$(sed -n 's/^ExecStart=//p' /etc/systemd/system/$UNIT | tail -n1)
    [[ -n $exec ]] || { say "no ExecStart= in the installed unit"; return 1; }
    [[ " $exec " == *" serve "* ]] || { say "the unit's ExecStart is not \`dualvd serve ...\`: $exec"; return 1; }
    exec=$(sed -E 's/ --drive[ =][a-z]+//g' <<<"$exec")
    exec+=" --drive mock"
    if [[ $VM_RATE_HZ != shipped ]]; then
        local cfg
        cfg=$(sed -nE 's/.* --config[ =]([^ ]+).*/\1/p' <<<"$exec")
        [[ -n $cfg ]] || { cfg=$SRC/config/dual-v.toml; exec+=" --config $cfg"; }
        [[ -f $cfg ]] || { say "the configuration $cfg of ExecStart does not exist"; return 1; }
        grep -qE '^rate_hz *= *[0-9.]+' "$cfg" || { say "no rate_hz = ... line in $cfg"; return 1; }
        sed -E "s/^rate_hz *= *[0-9.]+/rate_hz = $VM_RATE_HZ.0/" "$cfg" >"$VM_CONFIG"
        chmod 0644 "$VM_CONFIG"
        exec=$(sed -E "s# --config[ =][^ ]+# --config $VM_CONFIG#" <<<"$exec")
        say "  $VM_CONFIG: $cfg with rate_hz = $VM_RATE_HZ (emulated CPU; DUALV_VM_RATE_HZ=shipped keeps $(sed -nE 's/^rate_hz *= *([0-9.]+).*/\1/p' "$cfg") Hz)"
    fi
    mkdir -p /etc/systemd/system/$UNIT.d
    cat >/etc/systemd/system/$UNIT.d/50-vm-test-mock.conf <<EOF
# Written by tests/systemd-vm/check-unit.sh: the shipped command on the mock drive.
[Service]
ExecStart=
ExecStart=$exec
EOF
    say "  drop-in ExecStart=$exec"
}

# ------------------------------------------------------------------- checks
# Installs as systemd/README.md says (section Install), plus the test's drop-in.
check_install() {
    local f
    for f in "$PAYLOAD/bin/dualvd" "$SRC/systemd/dualvd.service" "$SRC/systemd/dualv.sysusers.conf" "$SRC/config/dual-v.toml"; do
        [[ -f $f ]] || { fail "missing $f (pass --with .../dualvd to scripts/systemd-vm.sh)"; return; }
    done
    install -m 0755 "$PAYLOAD/bin/dualvd" "$BIN" &&
        install -m 0644 "$SRC/systemd/dualv.sysusers.conf" /usr/lib/sysusers.d/dualv.conf &&
        systemd-sysusers dualv.conf &&
        install -d -m 0755 /etc/dualv &&
        install -m 0644 "$SRC/config/dual-v.toml" /etc/dualv/dual-v.toml &&
        install -m 0644 "$SRC/systemd/dualvd.service" /etc/systemd/system/$UNIT ||
        { fail "an install step of systemd/README.md failed"; return; }
    getent passwd dualv >/dev/null || { fail "systemd-sysusers did not create user dualv"; return; }
    getent group dualv >/dev/null || { fail "systemd-sysusers did not create group dualv"; return; }
    # The test's member of group dualv (a user of the lab who may read and command).
    printf 'm %s dualv\n' "$MEMBER" | systemd-sysusers - || { fail "cannot add $MEMBER to group dualv"; return; }
    id -nG "$MEMBER" | has -w dualv || { fail "$MEMBER is not in group dualv"; return; }
    if id -nG "$OUTSIDER" | has -w dualv; then fail "$OUTSIDER is in group dualv"; return; fi
    make_dropin || { fail "cannot write the drop-in"; return; }
    systemctl daemon-reload || { fail "systemctl daemon-reload failed"; return; }
    local out
    out=$(systemd-analyze verify --man=no /etc/systemd/system/$UNIT 2>&1) || { say "$out"; fail "systemd-analyze verify failed"; return; }
    [[ -z $out ]] || { say "$out"; fail "systemd-analyze verify printed diagnostics"; return; }
    [[ $(prop LoadState) == loaded ]] || { fail "LoadState is $(prop LoadState)"; return; }
    pass "installed per systemd/README.md; user and group dualv exist (uid $(id -u dualv)); verify clean"
}

check_enable() {
    requires install || return
    systemctl enable "$UNIT" 2>&1 | sed 's/^/  /'
    [[ $(systemctl is-enabled "$UNIT") == enabled ]] || { fail "is-enabled says $(systemctl is-enabled "$UNIT")"; return; }
    [[ -L /etc/systemd/system/multi-user.target.wants/$UNIT ]] || { fail "no multi-user.target.wants link"; return; }
    pass "systemctl enable: wanted by multi-user.target"
}

# Not needed by the mock, but the CAN emulator may later run in this VM.
check_vcan_modules() {
    modprobe vcan || { fail "modprobe vcan failed"; return; }
    modprobe can-raw || { fail "modprobe can-raw failed"; return; }
    ip link add dev vcan0 type vcan || { fail "ip link add dev vcan0 type vcan failed"; return; }
    ip link set up dev vcan0 || { fail "ip link set up vcan0 failed"; return; }
    ip -d link show dev vcan0 | has link/can || { fail "vcan0 is not a CAN interface"; return; }
    pass "modprobe vcan can-raw; vcan0 up ($(lsmod | awk '/^(vcan|can_raw|can|can_dev) /{printf "%s ", $1}'))"
}

# Type=notify: the unit is `activating` until the daemon's READY=1, then `active`, and
# the service starts Idle: the READY=1 notification itself carries STATUS=idle (...).
# systemd's debug log (on only for this start) shows the notification.
check_start_ready() {
    requires install || return
    load_props Type NotifyAccess
    [[ ${P[Type]} == notify ]] || { fail "Type=${P[Type]}, not notify"; return; }
    [[ ${P[NotifyAccess]} == main ]] || { fail "NotifyAccess=${P[NotifyAccess]}, not main"; return; }
    local c states="" s last="" t0
    c=$(journal_cursor -u "$UNIT")
    systemctl log-level debug
    t0=$(now_s)
    systemctl start --no-block "$UNIT" || { systemctl log-level info; fail "systemctl start failed"; return; }
    local limit=$((SECONDS + 120))
    while ((SECONDS < limit)); do
        s=$(systemctl show --value -p ActiveState -p SubState "$UNIT" | paste -sd/)
        [[ $s == "$last" ]] || { states+="${states:+ -> }$s"; last=$s; }
        [[ $s == active/* || $s == failed/* || $s == inactive/dead && -n ${states#inactive/dead} ]] && break
        sleep 0.05
    done
    systemctl log-level info
    say "  states seen: $states"
    [[ $last == active/running ]] || { journalctl -u "$UNIT" -b --no-pager -n 30 | sed 's/^/  /'; fail "the unit did not reach active/running (last: $last)"; return; }
    [[ $states == *activating/start* ]] || { fail "never saw activating/start before active (states: $states)"; return; }
    local pid start_us active_us j order
    load_props MainPID ExecMainStartTimestampMonotonic ActiveEnterTimestampMonotonic
    pid=${P[MainPID]} start_us=${P[ExecMainStartTimestampMonotonic]} active_us=${P[ActiveEnterTimestampMonotonic]}
    # The READY=1 message from the main process, as systemd logged it, and what systemd
    # did next. PID 1 handles one event at a time and logs in that order, so the
    # journal's order is the order of events (its timestamps are journald's times of
    # receipt, later than the events: they cannot be compared with ActiveEnter).
    wait_journal 10 "$c" "Got notification message from PID $pid \\(READY=1" -u "$UNIT" ||
        { fail "systemd logged no READY=1 notification from PID $pid"; return; }
    j=$(journal_after "$c" -u "$UNIT")
    order=$(grep -oE "Got notification message from PID $pid \\(READY=1|Changed start -> running|Started dualvd" <<<"$j" |
        head -n 3 | sed 's/Got notification.*/READY/; s/Changed.*/running/; s/Started.*/started/' | paste -sd' ')
    say "  systemd's messages, in order: $order"
    [[ $order == "READY running started" ]] || { fail "expected READY=1, then 'Changed start -> running', then 'Started': got '$order'"; return; }
    # Idle from the first notification on: READY=1 and STATUS=idle in the same message.
    local ready_msg
    ready_msg=$(grep -E "Got notification message from PID $pid \\(READY=1" <<<"$j" | head -n1)
    say "  $ready_msg"
    [[ $ready_msg =~ STATUS=idle\ \(cycle\ [0-9]+ ]] || { fail "the READY=1 notification does not carry STATUS=idle (cycle N): '$ready_msg'"; return; }
    # And the daemon had logged its start-up (configuration, gain set checked at the
    # rate) before active: journald stamped that line when it received it, so it was
    # sent before that stamp.
    local plan_us
    plan_us=$(journal_after "$c" -u "$UNIT" -o json SYSLOG_IDENTIFIER=dualvd |
        grep -F '"MESSAGE":"gain set ' | head -n1 | sed -n 's/.*"__MONOTONIC_TIMESTAMP":"\([0-9]*\)".*/\1/p')
    [[ -n $plan_us ]] || { fail "no 'gain set ... Hz ... (stable)' start-up line of the daemon in the journal"; return; }
    ((plan_us < active_us)) || { fail "active (${active_us} µs) before the daemon's start-up line was received (${plan_us} µs)"; return; }
    local st
    st=$(prop StatusText)
    [[ $st =~ ^idle\ \(cycle\ [0-9]+\)$ ]] || { fail "StatusText right after start is '$st', not 'idle (cycle N)'"; return; }
    us_to_s $((active_us - start_us)) >"$RESULTS/ready_s"
    pass "activating until READY=1 from the main PID $pid, idle from the first STATUS= on (StatusText then '$st'); exec to active $(us_to_s $((active_us - start_us))) s, $(us_to_s $((active_us - plan_us))) s after the daemon logged its start-up (start called at ${t0} s of uptime)"
}

# STATUS=: "<state> (cycle N)", and the cycle count moves.
check_status_text() {
    requires start_ready || return
    local s1 s2 n1 n2
    s1=$(prop StatusText)
    [[ $s1 =~ ^$STATE_RE\ \(cycle\ ([0-9]+)\)$ ]] || { fail "StatusText '$s1' is not '<state> (cycle N)'"; return; }
    n1=${BASH_REMATCH[2]}
    _status_moved() { s2=$(prop StatusText); [[ $s2 =~ ^$STATE_RE\ \(cycle\ ([0-9]+)\)$ ]] && n2=${BASH_REMATCH[2]} && ((n2 > n1)); }
    wait_until 10 _status_moved || { fail "StatusText did not advance in 10 s: '$s1' then '$s2'"; return; }
    pass "StatusText '$s1' then '$s2'"
}

# The daemon logs to the journal natively (tracing-journald, with priorities).
check_journal() {
    requires start_ready || return
    local inv n
    inv=$(prop InvocationID)
    wait_until 10 _journal_has "" "robot is SIMULATED" -u "$UNIT" _SYSTEMD_INVOCATION_ID="$inv" ||
        { journalctl -b -u "$UNIT" --no-pager | tail -n 20 | sed 's/^/  /'; fail "journalctl -u $UNIT has no 'robot is SIMULATED' line of this start"; return; }
    journalctl -q -b -u "$UNIT" -p warning SYSLOG_IDENTIFIER=dualvd -o cat --no-pager | has "robot is SIMULATED" ||
        { fail "the mock warning is not logged at priority warning under SYSLOG_IDENTIFIER=dualvd"; return; }
    journal_after "" -u "$UNIT" _SYSTEMD_INVOCATION_ID="$inv" | has -E "gain set .* Hz" ||
        { fail "no gain-set line in the journal"; return; }
    wait_until 10 _journal_has "" "^serving on $SOCKET .*Idle, torque off" -u "$UNIT" _SYSTEMD_INVOCATION_ID="$inv" SYSLOG_IDENTIFIER=dualvd ||
        { fail "no 'serving on $SOCKET ... Idle, torque off' line of the daemon"; return; }
    n=$(journalctl -q -b -u "$UNIT" SYSLOG_IDENTIFIER=dualvd -o cat --no-pager | wc -l)
    journalctl -q -b -u "$UNIT" SYSLOG_IDENTIFIER=dualvd -o short-monotonic --no-pager | head -n 5 | sed 's/^/  /'
    pass "$n daemon line(s) in journalctl -u $UNIT (the mock warning at priority warning, 'serving on $SOCKET ... Idle, torque off')"
}

# `dualvd ctl status` as a member of dualv: answered, and the service is Idle with no
# torque, no fault, no experiment. The socket is 0660 dualv:dualv in /run/dualv (0750).
check_ctl_member() {
    requires start_ready || return
    local m
    m=$(stat -c '%U:%G %a %F' /run/dualv) || { fail "no /run/dualv (RuntimeDirectory=dualv)"; return; }
    [[ $m == "dualv:dualv 750 directory" ]] || { fail "/run/dualv is '$m', expected dualv:dualv 750"; return; }
    m=$(stat -c '%U:%G %a %F' "$SOCKET") || { fail "no $SOCKET"; return; }
    [[ $m == "dualv:dualv 660 socket" ]] || { fail "$SOCKET is '$m', expected a dualv:dualv 660 socket"; return; }
    local out rc
    out=$(as_user "$MEMBER" "$BIN" ctl status 2>&1)
    rc=$?
    say "$out" | sed 's/^/  /'
    ((rc == 0)) || { fail "dualvd ctl status as $MEMBER exited $rc"; return; }
    status_json || { fail "dualvd ctl --json status as $MEMBER exited $?: $CTL_ERR"; return; }
    local st
    st=$(jget state "$CTL")
    [[ $st == idle ]] || { fail "state '$st' before any command, not idle: $CTL"; return; }
    zero_torque "$CTL" || { fail "torque before any command is not zero: $(jget torque_nm "$CTL")"; return; }
    [[ $(jget fault "$CTL") == null ]] || { fail "a fault before any command: $CTL"; return; }
    [[ $(jget experiment "$CTL") == null ]] || { fail "an experiment before any command: $CTL"; return; }
    [[ $(jget desired_pose "$CTL") == null ]] || { fail "a desired pose with torque off: $CTL"; return; }
    [[ $(jget pose "$CTL") != null ]] || { fail "no measured pose while idle (the encoders are read): $CTL"; return; }
    pass "$MEMBER (group dualv): ctl status exit 0; state idle, torque_nm $(jget torque_nm "$CTL"), no fault, no experiment; $SOCKET dualv:dualv 0660 in /run/dualv 0750"
}

# `dualvd ctl` as a user outside dualv: the kernel refuses the connect (EACCES), ctl says
# "permission denied" and exits 1, and nothing reaches the daemon. Twice: as installed
# (/run/dualv 0750 already stops the path lookup), and with /run/dualv opened to others
# for a moment (o+x), so that the socket's own 0660 is what refuses.
check_ctl_outsider() {
    requires start_ready ctl_member || return
    status_json || { fail "ctl status as $MEMBER failed: $CTL_ERR"; return; }
    local seq0 out rc
    seq0=$(grep -oE '"last_command":\{[^}]*\}' <<<"$CTL")
    _outsider_refused() { # ARGS of ctl: as the outsider, it must fail with EACCES, exit 1
        out=$(as_user "$OUTSIDER" "$BIN" ctl "$@" 2>&1)
        rc=$?
        say "  as $OUTSIDER: dualvd ctl $*: exit $rc: $out"
        ((rc == 1)) || { fail "dualvd ctl $* as $OUTSIDER exited $rc, expected 1 (no daemon: permission denied)"; return 1; }
        [[ $out == *"permission denied"* && $out == *"os error 13"* ]] || { fail "dualvd ctl $* as $OUTSIDER failed, but not with EACCES from the kernel: $out"; return 1; }
    }
    _outsider_refused status || return
    _outsider_refused enable || return
    chmod o+x /run/dualv || { fail "chmod o+x /run/dualv failed"; return; }
    _outsider_refused enable
    rc=$?
    chmod o-x /run/dualv
    ((rc == 0)) || return
    [[ $(stat -c %a /run/dualv) == 750 ]] || { fail "/run/dualv not restored to 0750"; return; }
    status_json || { fail "ctl status as $MEMBER failed afterwards: $CTL_ERR"; return; }
    [[ $(jget state "$CTL") == idle ]] || { fail "the state changed to $(jget state "$CTL")"; return; }
    [[ $(grep -oE '"last_command":\{[^}]*\}' <<<"$CTL") == "$seq0" ]] || { fail "a command reached the control thread: $seq0 -> $(grep -oE '"last_command":\{[^}]*\}' <<<"$CTL")"; return; }
    pass "$OUTSIDER: ctl status/enable exit 1 with 'permission denied (os error 13)', through /run/dualv 0750 and through the socket's own 0660 alone; still idle, no command taken"
}

# One experiment on the mock, commanded by the member: enable (Holding), run --cycles 1,
# wait with ctl status --json until it is over (Holding, no experiment), and its folder
# under /var/lib/dualv/runs/ has telemetry.csv and metrics.json (outcome completed).
check_experiment() {
    requires start_ready ctl_member || return
    local t0=$SECONDS st name path
    ctl enable || { fail "ctl enable exited $?: $CTL $CTL_ERR"; return; }
    st=$(jget state "$CTL")
    [[ $st == holding ]] || { fail "after enable the state is '$st', not holding: $CTL"; return; }
    ctl run --cycles 1 || { fail "ctl run --cycles 1 exited $?: $CTL $CTL_ERR"; return; }
    say "  run: $CTL"
    name=$(jget experiment "$CTL") path=$(jget path "$CTL")
    [[ -n $name && $path == "$RUNS_DIR/$name" ]] || { fail "the run reply names no folder under $RUNS_DIR: $CTL"; return; }
    status_json && say "  status: state $(jget state "$CTL"), phase $(jget phase "$CTL"), experiment $(jget name "$CTL")"
    local seen=""
    _ended() {
        status_json || return 1
        st=$(jget state "$CTL")
        [[ $seen == *"$st"* ]] || seen+="${seen:+ -> }$st"
        [[ $st == holding && $(jget experiment "$CTL") == null ]]
    }
    wait_until 180 _ended || { fail "the experiment did not end within 180 s (states seen: $seen; last: $CTL)"; return; }
    say "  states seen by ctl status --json: $seen; ended after $((SECONDS - t0)) s"
    [[ $seen == *running* ]] || { fail "ctl status never showed it running (states: $seen)"; return; }
    wait_until 20 test -f "$path/metrics.json" || { ls -l "$path" | sed 's/^/  /'; fail "no $path/metrics.json"; return; }
    ls -l "$path" | sed 's/^/  /'
    [[ -f $path/telemetry.csv && ! -e $path/telemetry.csv.partial ]] || { fail "no complete $path/telemetry.csv"; return; }
    local rows
    rows=$(($(wc -l <"$path/telemetry.csv") - 1))
    ((rows > 100)) || { fail "telemetry.csv has only $rows rows"; return; }
    awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "state") c = i; next } c && $c == 4 { n++ } END { exit !(n > 0) }' "$path/telemetry.csv" ||
        { fail "telemetry.csv has no row in state Running (4)"; return; }
    grep -qE '"outcome": *"completed"' "$path/metrics.json" || { fail "metrics.json: outcome is not completed: $(grep -E '"outcome"' "$path/metrics.json")"; return; }
    grep -qE '"rms_exy_mm": *[0-9]' "$path/metrics.json" || { fail "metrics.json has no rms_exy_mm"; return; }
    ctl runs || { fail "ctl runs exited $?"; return; }
    grep -oE "\{[^{}]*\"name\":\"$name\"[^{}]*\}" <<<"$CTL" | has '"complete":true' || { fail "ctl runs does not list $name as complete: $CTL"; return; }
    wait_until 10 _journal_has "" "^experiment $name finished \(completed\)" -u "$UNIT" SYSLOG_IDENTIFIER=dualvd ||
        { fail "the journal has no 'experiment $name finished (completed)'"; return; }
    pass "enable -> holding, run --cycles 1 -> running -> holding in $((SECONDS - t0)) s; $path: telemetry.csv ($rows rows), metrics.json (outcome completed, $(grep -oE '"(rms_exy_mm|realtime_factor)": *[0-9.e+-]+' "$path/metrics.json" | paste -sd' ')); listed complete by ctl runs"
}

# SIGSTOP of the main process in the middle of an experiment: no WATCHDOG=1 for longer
# than WatchdogSec, so systemd kills it with SIGABRT (WatchdogSignal) and
# Restart=on-failure starts it again (restart_idle checks what the new process does).
check_watchdog_restart() {
    requires start_ready ctl_member || return
    is_active || { fail "the unit is not active before the test ($(prop ActiveState))"; return; }
    # The robot in motion when the process stalls: an experiment that runs for a while.
    start_run "$LONG_RUN_CYCLES" || { fail "could not start an experiment to interrupt"; return; }
    say "  experiment $RUN_NAME running ($(jget phase "$CTL"), $(jget elapsed_s "$CTL") s)"
    printf '%s\n' "$RUN_NAME" >"$RESULTS/interrupted_run"
    find "$RUNS_DIR" -mindepth 1 -maxdepth 1 -type d | wc -l >"$RESULTS/runs_before_kill"
    local pid n0 wd c t0 pid2 n1 restart_s
    load_props MainPID NRestarts WatchdogUSec WatchdogSignal RestartUSec Restart
    pid=${P[MainPID]} n0=${P[NRestarts]} wd=${P[WatchdogUSec]} restart_s="Restart=${P[Restart]}, RestartSec=${P[RestartUSec]}"
    [[ $wd != 0 && -n $wd ]] || { fail "no watchdog configured (WatchdogUSec=$wd)"; return; }
    [[ ${P[WatchdogSignal]} == 6 ]] || say "  note: WatchdogSignal=${P[WatchdogSignal]} (not SIGABRT)"
    c=$(journal_cursor -u "$UNIT")
    t0=$(now_s)
    kill -STOP "$pid" || { fail "kill -STOP $pid failed"; return; }
    echo "$pid" >>"$RESULTS/watchdog_provoked"
    say "  SIGSTOP to PID $pid at ${t0} s (WatchdogSec=$wd, $restart_s)"
    wait_journal 30 "$c" "Watchdog timeout" -u "$UNIT" || { kill -CONT "$pid"; fail "no 'Watchdog timeout' from systemd within 30 s"; return; }
    local t_wd
    t_wd=$(now_s)
    _restarted() { load_props MainPID ActiveState; pid2=${P[MainPID]}; [[ $pid2 != 0 && $pid2 != "$pid" && ${P[ActiveState]} == active ]]; }
    wait_until 120 _restarted || { journal_after "$c" -u "$UNIT" | sed 's/^/  /'; fail "not active again with a new PID within 120 s (MainPID=$(prop MainPID), $(prop ActiveState)/$(prop SubState))"; return; }
    local t_up
    t_up=$(now_s)
    journal_after "$c" -u "$UNIT" | grep -E "Watchdog|[Kk]illing|signal|exited|Failed|restart|Started|Stopped" | sed 's/^/  /'
    local j
    j=$(journal_after "$c" -u "$UNIT")
    grep -qE "Watchdog timeout \(limit [^)]*\)!" <<<"$j" || { fail "no 'Watchdog timeout (limit ...)!'"; return; }
    grep -qE "Killing process $pid \(dualvd\) with signal SIGABRT" <<<"$j" || { fail "no 'Killing process $pid (dualvd) with signal SIGABRT'"; return; }
    grep -qE "Main process exited, code=(dumped|killed), status=6/ABRT" <<<"$j" || { fail "the main process did not end by SIGABRT"; return; }
    grep -qE "Failed with result 'watchdog'" <<<"$j" || { fail "no \"Failed with result 'watchdog'\""; return; }
    # The pause before the restart, from journald's receipt times of systemd's two
    # messages (shown, not asserted: a delayed receipt would skew it).
    local gap
    gap=$(journal_after "$c" -u "$UNIT" -o json | grep -E "Failed with result 'watchdog'|Scheduled restart job" |
        sed -n 's/.*"__MONOTONIC_TIMESTAMP":"\([0-9]*\)".*/\1/p' | head -n 2 | paste -sd' ' |
        awk 'NF == 2 { printf "%.1f", ($2 - $1) / 1e6 }')
    n1=$(prop NRestarts)
    ((n1 == n0 + 1)) || { fail "NRestarts went from $n0 to $n1, expected $((n0 + 1))"; return; }
    # The new process is up through READY=1 again, with its own STATUS=.
    [[ $(prop StatusText) =~ ^$STATE_RE\ \(cycle ]] || { fail "the restarted daemon's StatusText is '$(prop StatusText)'"; return; }
    pass "SIGSTOP of $pid during experiment $RUN_NAME: watchdog timeout after $(awk -v a="$t0" -v b="$t_wd" 'BEGIN{printf "%.1f", b-a}') s (seen by the poll), SIGABRT, restart scheduled ${gap:-?} s after the kill ($restart_s), PID $pid2 active again $(awk -v a="$t0" -v b="$t_up" 'BEGIN{printf "%.1f", b-a}') s after the SIGSTOP; NRestarts $n0 -> $n1"
}

# After the watchdog restart the service is Idle and stays so: torque off, no desired
# pose, no experiment, the pose does not change; the interrupted experiment is not
# resumed or re-run (it stays on disk, finished as `interrupted`).
check_restart_idle() {
    requires watchdog_restart || return
    local st n
    st=$(prop StatusText) n=$(prop NRestarts)
    [[ $st =~ ^idle\ \(cycle\ [0-9]+\)$ ]] || { fail "StatusText after the restart is '$st', not 'idle (cycle N)'"; return; }
    ((n >= 1)) || { fail "NRestarts=$n"; return; }
    local i pose0="" pose t0=$SECONDS
    # 6 status samples, 0.25 s apart (each costs 1-2 s of forks under TCG): always idle,
    # no torque, no desired pose. idle_log covers every logged period of the process.
    for i in $(seq 1 6); do
        status_json || { fail "ctl status after the restart exited $?: $CTL_ERR"; return; }
        st=$(jget state "$CTL")
        [[ $st == idle ]] || { fail "state '$st' after the restart (sample $i): $CTL"; return; }
        zero_torque "$CTL" || { fail "torque after the restart (sample $i): $(jget torque_nm "$CTL")"; return; }
        [[ $(jget desired_pose "$CTL") == null && $(jget experiment "$CTL") == null && $(jget fault "$CTL") == null ]] ||
            { fail "after the restart (sample $i): a desired pose, an experiment or a fault: $CTL"; return; }
        pose=$(grep -oE '"pose":\{[^}]*\}' <<<"$CTL")
        [[ -n $pose ]] || { fail "no measured pose after the restart: $CTL"; return; }
        [[ -n $pose0 ]] || pose0=$pose
        sleep 0.25
    done
    # The measured pose is shown, not compared: the mock's plant has cogging (0.05 N·m,
    # 32 per turn) and a Coulomb friction smoothed to zero at rest, so with the torque
    # off it slides into the nearest detent after every (re)start, from its fixed start
    # pose, by up to a few mm and degrees. That is the simulated robot, not a command: the torque
    # is what the daemon controls, and idle_log checks it in every logged period.
    local name before now
    name=$(cat "$RESULTS/interrupted_run") before=$(cat "$RESULTS/runs_before_kill")
    now=$(find "$RUNS_DIR" -mindepth 1 -maxdepth 1 -type d | wc -l)
    ((now == before)) || { fail "$((now - before)) new experiment folder(s) after the restart: something ran on its own"; return; }
    # The restart finishes the killed experiment's folder (docs/service.md): metrics.json
    # with outcome `interrupted`, the streamed files renamed telemetry.interrupted-*.
    [[ -d $RUNS_DIR/$name && -e $RUNS_DIR/$name/metrics.json ]] || { fail "the interrupted experiment $name is not on disk with a metrics.json written at the restart"; return; }
    grep -q '"outcome": *"interrupted"' "$RUNS_DIR/$name/metrics.json" || { fail "$name/metrics.json does not say outcome interrupted: $(head -c 300 "$RUNS_DIR/$name/metrics.json")"; return; }
    ls "$RUNS_DIR/$name"/telemetry.interrupted-*.csv >/dev/null 2>&1 || { fail "$name has no telemetry.interrupted-*.csv: $(ls -A "$RUNS_DIR/$name" | tr '\n' ' ')"; return; }
    ctl runs || { fail "ctl runs exited $?"; return; }
    grep -oE "\{[^{}]*\"name\":\"$name\"[^{}]*\}" <<<"$CTL" | has '"outcome":"interrupted"' || { fail "ctl runs does not list $name as interrupted: $CTL"; return; }
    pass "restarted service (NRestarts=$n, StatusText '$(prop StatusText)'): 6 status samples over $((SECONDS - t0)) s all idle, torque 0, no desired pose (measured ${pose0#\"pose\":} then ${pose#\"pose\":}); interrupted $name finished as interrupted (metrics.json, telemetry.interrupted-*.csv), not re-run"
}

# systemctl stop = SIGTERM = controlled stop, in the middle of an experiment: the motion
# brakes to rest, the torque ramps to zero, the drives are disabled, the experiment is
# closed (outcome shutdown, telemetry ending Idle with zero torque), exit 0.
# Needs `enable`: an inactive unit that nothing references is unloaded at once, and
# `systemctl show` then reports a fresh unit (ExecMainCode=0). systemd's debug message
# "Main process exited, code=exited, status=0/SUCCESS" (debug is on only for the stop)
# is the direct evidence; the properties must agree with it.
check_controlled_stop() {
    requires start_ready enable ctl_member || return
    is_active || { fail "the unit is not active before the stop ($(prop ActiveState))"; return; }
    start_run "$LONG_RUN_CYCLES" || { fail "could not start an experiment to stop"; return; }
    local name=$RUN_NAME path=$RUN_PATH
    [[ -n $ENABLE_CYCLE ]] && printf '%s\n' "$ENABLE_CYCLE" >"$RESULTS/stop_enable_cycle"
    say "  experiment $name running ($(jget phase "$CTL"), $(jget elapsed_s "$CTL") s)"
    local inv pid c t0 t1 j
    load_props InvocationID MainPID
    inv=${P[InvocationID]} pid=${P[MainPID]}
    rm -f -- "$STATE_DIR/rt-stats.json"
    c=$(journal_cursor -u "$UNIT")
    t0=$(now_s)
    systemctl log-level debug
    systemctl stop "$UNIT" || { systemctl log-level info; fail "systemctl stop failed"; return; }
    t1=$(now_s)
    systemctl log-level info
    wait_journal 10 "$c" "Main process exited, code=exited, status=0/SUCCESS" -u "$UNIT" ||
        { journal_after "$c" -u "$UNIT" | grep -E "Main process|Failed|Killing|timed out" | sed 's/^/  /'; fail "systemd logged no 'Main process exited, code=exited, status=0/SUCCESS'"; return; }
    load_props ActiveState ExecMainCode ExecMainStatus Result
    say "  ExecMainCode=${P[ExecMainCode]} ExecMainStatus=${P[ExecMainStatus]} Result=${P[Result]} ActiveState=${P[ActiveState]}"
    [[ ${P[ActiveState]} == inactive ]] || { fail "ActiveState=${P[ActiveState]} after the stop"; return; }
    [[ ${P[ExecMainCode]} == 1 ]] || { fail "ExecMainCode=${P[ExecMainCode]}: the process did not exit by itself (1 = exited)"; return; }
    [[ ${P[ExecMainStatus]} == 0 ]] || { fail "ExecMainStatus=${P[ExecMainStatus]}, not 0"; return; }
    [[ ${P[Result]} == success ]] || { fail "Result=${P[Result]}"; return; }
    j=$(journal_after "$c" -u "$UNIT")
    if grep -qE "timed out|SIGKILL" <<<"$j"; then fail "systemd had to escalate: $(grep -E 'timed out|SIGKILL' <<<"$j" | head -n1)"; return; fi
    wait_until 10 _journal_has "" "^dualvd serve ended idle " -u "$UNIT" _SYSTEMD_INVOCATION_ID="$inv" ||
        { journal_after "" -u "$UNIT" _SYSTEMD_INVOCATION_ID="$inv" | tail -n 10 | sed 's/^/  /'; fail "the log has no 'dualvd serve ended idle' (the ramp to torque off)"; return; }
    journal_after "" -u "$UNIT" _SYSTEMD_INVOCATION_ID="$inv" | grep -E "^(rt: |dualvd serve ended |experiment )" | sed 's/^/  /'
    journal_after "" -u "$UNIT" _SYSTEMD_INVOCATION_ID="$inv" | has -E "^experiment $name finished \(shutdown\)" ||
        { fail "the log has no 'experiment $name finished (shutdown)'"; return; }
    [[ -f $STATE_DIR/rt-stats.json ]] || { fail "no $STATE_DIR/rt-stats.json after the stop"; return; }
    grep -qE '"exit": *"completed"' "$STATE_DIR/rt-stats.json" || { fail "rt-stats.json: exit is $(grep -oE '"exit": *"[^"]*"' "$STATE_DIR/rt-stats.json"), not \"completed\""; return; }
    grep -qE '"stop_requests": *1\b' "$STATE_DIR/rt-stats.json" || { fail "rt-stats.json: stop_requests is not 1"; return; }
    # The experiment's folder is complete, and its telemetry shows the stop: rows in
    # state Stopping (5), the last row Idle (8) with zero torque.
    [[ -f $path/metrics.json && -f $path/telemetry.csv && ! -e $path/telemetry.csv.partial ]] ||
        { ls -l "$path" | sed 's/^/  /'; fail "$path is not complete (metrics.json, telemetry.csv)"; return; }
    grep -qE '"outcome": *"shutdown"' "$path/metrics.json" || { fail "metrics.json: outcome is $(grep -oE '"outcome": *"[^"]*"' "$path/metrics.json"), not shutdown"; return; }
    local sum n_stop last_state last_tau
    sum=$(csv_summary "$path/telemetry.csv")
    read -r n_stop last_state last_tau <<<"$sum"
    ((n_stop > 10)) || { fail "telemetry.csv has $n_stop rows in Stopping (5): no brake and ramp"; return; }
    [[ $last_state == 8 ]] || { fail "the last telemetry row is in state $last_state, not Idle (8)"; return; }
    awk -v t="$last_tau" 'BEGIN { exit !(t + 0 == 0) }' || { fail "the last telemetry row has torque $last_tau N·m"; return; }
    pass "PID $pid stopped during $name in $(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.1f", b-a}') s: exit status 0 (systemd: code=exited, status=0/SUCCESS), result success, no escalation; rt-stats.json exit completed, 1 stop request; the experiment closed as shutdown with $n_stop telemetry rows of brake and ramp, ending Idle with zero torque"
}

# The restarted process's own record of its idle time, complete once its controlled
# stop has flushed it: in the rolling log (telemetry/rolling.csv, one row every
# telemetry_every periods and every switch between experiments), every row from its
# first period until the period that took controlled_stop's `enable` is Idle (8) with
# zero torque on all four motors.
check_idle_log() {
    requires restart_idle controlled_stop || return
    local csv=$STATE_DIR/telemetry/rolling.csv enable_cycle
    [[ -f $csv ]] || { fail "no $csv"; return; }
    enable_cycle=$(cat "$RESULTS/stop_enable_cycle" 2>/dev/null)
    [[ $enable_cycle =~ ^[0-9]+$ ]] || { fail "controlled_stop did not record the cycle of its enable"; return; }
    # The restarted process's rows start where the cycle number drops (a new process
    # counts from 0). A row cut by the SIGABRT has the wrong number of fields.
    local out
    out=$(awk -F, -v until="$enable_cycle" '
        NR == 1 { nf = NF; for (i = 1; i <= NF; i++) { if ($i == "cycle") cy = i; if ($i == "state") st = i; if ($i ~ /^tau[1-4]_nm$/) t[$i] = i }; next }
        NF != nf { bad++; next }
        $cy + 0 < prev { start = NR; n = 0; idle = 0; moved = ""; first = $cy }
        { prev = $cy + 0 }
        start && $cy + 0 < until {
            n++
            torque = 0; for (k in t) if ($t[k] + 0 != 0) torque = 1
            if ($st == 8 && !torque) idle++; else if (moved == "") moved = $0
        }
        END { printf "%d %d %d %s %s\n", n, idle, bad, first == "" ? "-" : first, moved == "" ? "-" : moved }' "$csv")
    local n idle bad first moved
    read -r n idle bad first moved <<<"$out"
    say "  $csv: the restarted process logged $n row(s) from cycle $first until its enable at cycle $enable_cycle; $bad malformed row(s) in the file"
    ((n > 0)) || { fail "no rows of the restarted process before its enable in $csv"; return; }
    ((bad <= 1)) || { fail "$bad malformed rows in $csv (at most one, cut by the SIGABRT, is expected)"; return; }
    ((idle == n)) || { fail "$((n - idle)) of $n rows before the enable are not Idle with zero torque; the first: $moved"; return; }
    pass "rolling log: all $n rows of the restarted process before the operator's enable (cycles $first..$((enable_cycle - 1))) Idle (8) with torque 0"
}

# systemd-analyze security of the loaded unit, by the running manager.
check_security() {
    requires install || return
    local out line score
    out=$(systemd-analyze security --no-pager "$UNIT" 2>&1)
    line=$(grep -E 'Overall exposure level for' <<<"$out")
    score=$(sed -nE 's/.*: *([0-9]+(\.[0-9]+)?).*/\1/p' <<<"$line")
    [[ -n $score ]] || { say "$out"; fail "no 'Overall exposure level' in systemd-analyze security"; return; }
    grep -E '^✗' <<<"$out" | sed 's/^/  /'
    awk -v s="$score" -v m="$MAX_EXPOSURE" 'BEGIN { exit !(s + 0 <= m + 0) }' || { fail "exposure $score > $MAX_EXPOSURE"; return; }
    pass "$line (<= $MAX_EXPOSURE)"
}

# The state directory: dualv:dualv 0750 (StateDirectory=), runs/ and the experiment
# folders not open to others either; a member of dualv reads the files, anyone else not.
check_state_dir_access() {
    requires install experiment controlled_stop || return
    local d m
    for d in "$STATE_DIR" "$OUT_DIR"; do
        m=$(stat -c '%U:%G %a' "$d") || { fail "no $d"; return; }
        [[ $m == "dualv:dualv 750" ]] || { fail "$d is $m, expected dualv:dualv 750"; return; }
    done
    local exp
    exp=$(find "$RUNS_DIR" -mindepth 2 -maxdepth 2 -name metrics.json | head -n1)
    [[ -n $exp ]] || { fail "no experiment with a metrics.json under $RUNS_DIR"; return; }
    for d in "$RUNS_DIR" "${exp%/*}"; do
        m=$(stat -c '%U:%G %a' "$d") || { fail "no $d"; return; }
        [[ $m == dualv:dualv\ 7[0-5]0 ]] || { fail "$d is $m, expected dualv:dualv and no access for others"; return; }
    done
    local f out
    for f in "$STATE_DIR/rt-stats.json" "$exp"; do
        as_user "$MEMBER" cat "$f" >/dev/null || { fail "$MEMBER (in group dualv) cannot read $f: the negative test below would prove nothing"; return; }
    done
    as_user "$MEMBER" ls "$RUNS_DIR" >/dev/null || { fail "$MEMBER cannot list $RUNS_DIR"; return; }
    for d in "$STATE_DIR" "$RUNS_DIR"; do
        if out=$(as_user "$OUTSIDER" ls "$d" 2>&1); then fail "$OUTSIDER can list $d: $out"; return; fi
        [[ $out == *"Permission denied"* ]] || { fail "listing $d as $OUTSIDER failed, but not with EACCES: $out"; return; }
    done
    for f in "$STATE_DIR/rt-stats.json" "$exp"; do
        if out=$(as_user "$OUTSIDER" cat "$f" 2>&1); then fail "$OUTSIDER can read $f"; return; fi
        [[ $out == *"Permission denied"* ]] || { fail "reading $f as $OUTSIDER failed, but not with EACCES: $out"; return; }
    done
    pass "$STATE_DIR and $OUT_DIR dualv:dualv 0750, runs/ and ${exp%/*} closed to others; $MEMBER reads rt-stats.json and metrics.json, $OUTSIDER gets 'Permission denied' listing and reading"
}

# Under TCG the 1 s watchdog must still not fire on its own: only the provoked one.
check_no_spurious_watchdog() {
    requires start_ready || return
    local n provoked
    n=$(journalctl -q -b -u "$UNIT" -o cat --no-pager | grep -c "Watchdog timeout")
    provoked=$(cat "$RESULTS/watchdog_provoked" 2>/dev/null | wc -l)
    ((n == provoked)) || { journalctl -q -b -u "$UNIT" -o short-monotonic --no-pager | grep -B2 -A2 "Watchdog timeout" | sed 's/^/  /'; fail "$n watchdog timeout(s) in this boot, $provoked provoked"; return; }
    pass "$n watchdog timeout(s), all provoked by the test"
}

# ws_handshake HOST PORT: a WebSocket opening handshake offering the Foxglove subprotocol,
# and the first bytes the server sends (the HTTP answer, then serverInfo and advertise),
# non-printable bytes as dots. Plain bash (/dev/tcp): the VM has no WebSocket client.
ws_handshake() {
    local host=$1 port=$2
    exec 3<>"/dev/tcp/$host/$port" || return 1
    printf 'GET / HTTP/1.1\r\nHost: %s:%s\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n' "$host" "$port" >&3
    timeout 5 head -c 700 <&3 | tr -c '[:print:]\n' '.'
    exec 3<&-
}

# The live Foxglove stream under the unit's sandbox. The shipped unit allows no IP socket
# (RestrictAddressFamilies without AF_INET): with [telemetry.live] enabled the service
# must still come up idle and say in the journal that the stream could not listen; with
# systemd/dualvd.service.d/live-telemetry.conf installed, a WebSocket client on loopback
# gets the Foxglove handshake and serverInfo. Runs last: it restarts the service twice.
check_live_telemetry() {
    requires start_ready || return
    [[ -f $VM_CONFIG ]] || { fail "no $VM_CONFIG (DUALV_VM_RATE_HZ=shipped): this check edits the test's copy of the configuration"; return; }
    local c resp dropin=$SRC/systemd/dualvd.service.d/live-telemetry.conf
    [[ -f $dropin ]] || { fail "no $dropin"; return; }
    sed -i '/^\[telemetry.live\]/,/^\[/ s/^enabled *= *false/enabled = true/' "$VM_CONFIG"
    sed -n '/^\[telemetry.live\]/,/^\[/p' "$VM_CONFIG" | has -x 'enabled = true' || { fail "could not enable [telemetry.live] in $VM_CONFIG"; return; }
    c=$(journal_cursor -u "$UNIT")
    systemctl restart "$UNIT" || { fail "systemctl restart failed"; return; }
    wait_journal 60 "$c" 'live telemetry.*(cannot|could not) listen' -u "$UNIT" ||
        { journal_after "$c" -u "$UNIT" | tail -n 15 | sed 's/^/  /'; fail "with the shipped unit, no 'live telemetry ... cannot listen' line in the journal"; return; }
    wait_until 30 _is_idle_active || { fail "the service did not stay up idle without the stream (ActiveState $(prop ActiveState), StatusText '$(prop StatusText)')"; return; }
    local refused
    refused=$(journal_after "$c" -u "$UNIT" | grep -E -m1 'live telemetry.*listen')
    install -D -m 0644 "$dropin" /etc/systemd/system/$UNIT.d/live-telemetry.conf || { fail "cannot install the drop-in"; return; }
    systemctl daemon-reload || { fail "daemon-reload failed"; return; }
    c=$(journal_cursor -u "$UNIT")
    systemctl restart "$UNIT" || { fail "systemctl restart with the drop-in failed"; return; }
    wait_journal 60 "$c" 'live telemetry on ws://127\.0\.0\.1:8765' -u "$UNIT" ||
        { journal_after "$c" -u "$UNIT" | tail -n 15 | sed 's/^/  /'; fail "with live-telemetry.conf, no 'live telemetry on ws://127.0.0.1:8765' line"; return; }
    resp=$(ws_handshake 127.0.0.1 8765) || { fail "cannot connect to 127.0.0.1:8765"; return; }
    say "$resp" | head -n 8 | sed 's/^/  /'
    [[ $resp == *"HTTP/1.1 101"* ]] || { fail "no 101 Switching Protocols"; return; }
    [[ $resp =~ [Ss]ec-[Ww]eb[Ss]ocket-[Pp]rotocol:\ foxglove\.websocket\.v1 ]] || { fail "the server did not select foxglove.websocket.v1"; return; }
    [[ $resp == *'"op":"serverInfo"'* ]] || { fail "no serverInfo message after the handshake"; return; }
    wait_until 30 _is_idle_active || { fail "not idle after the restart with the stream"; return; }
    pass "shipped sandbox: stream refused, service idle ('${refused:0:90}'); with live-telemetry.conf: 101, foxglove.websocket.v1, serverInfo on ws://127.0.0.1:8765"
}
_is_idle_active() { [[ $(prop ActiveState) == active && $(prop StatusText) =~ ^idle ]]; }

# -------------------------------------------------------------------- main
# Sourced (e.g. by a debugging script in the VM): the functions only.
[[ ${BASH_SOURCE[0]} == "$0" ]] || return 0
if [[ ${DUALV_VM:-} != 1 || $$ == 1 || $(cat /proc/1/comm) != systemd ]]; then
    say "check-unit: refusing to run outside the VM of scripts/systemd-vm.sh (DUALV_VM=1, systemd as PID 1): it installs into /usr/local, /etc and kills dualvd"
    exit 64
fi
# DUALV_CHECKS="install start_ready ...": run only these (in the order given).
if [[ -n ${DUALV_CHECKS:-} ]]; then read -r -a CHECKS <<<"$DUALV_CHECKS"; fi
rm -rf -- "$RESULTS"
mkdir -p "$RESULTS"
say "check-unit: $(systemctl --version | head -n1) as PID 1 ($(cat /proc/1/comm)), $(nproc) CPU(s), uptime $(now_s) s"
failed=0
for CHECK in "${CHECKS[@]}"; do
    t0=$SECONDS
    say "---- $CHECK"
    out=$(mktemp)
    # DUALV_CHECK_TRACE="NAME ...": run these checks under set -x.
    if [[ " ${DUALV_CHECK_TRACE:-} " == *" $CHECK "* ]]; then
        ( set -x; "check_$CHECK" ) 2>&1 | tee "$out"
    else
        ( "check_$CHECK" ) 2>&1 | tee "$out"
    fi
    rc=${PIPESTATUS[0]}
    if ((rc == 0)) && grep -q "^DUALV-CHECK PASS $CHECK:" "$out"; then
        : >"$RESULTS/$CHECK.pass"
    else
        grep -q "^DUALV-CHECK FAIL $CHECK:" "$out" || say "DUALV-CHECK FAIL $CHECK: ended with status $rc and no verdict"
        failed=$((failed + 1))
    fi
    rm -f -- "$out"
    say "     ($CHECK: $((SECONDS - t0)) s)"
done
say "check-unit: $((${#CHECKS[@]} - failed)) of ${#CHECKS[@]} check(s) passed"
if ((failed)); then
    say "check-unit: journal of $UNIT (last 40 lines):"
    journalctl -q -b -u "$UNIT" -o short-monotonic --no-pager | tail -n 40 | sed 's/^/  /'
fi
exit "$((failed > 100 ? 100 : failed))"
