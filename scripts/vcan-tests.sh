#!/usr/bin/env bash
# Run vcan integration test executables where a virtual CAN interface exists:
# natively on a host that can create vcan0, or else inside a small throw-away
# qemu VM booting a Debian kernel that has vcan as a module.
#
# See scripts/README-vcan.md. Run with --help for usage.
set -euo pipefail

SCRIPT_DIR=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
REPO=$(cd -- "$SCRIPT_DIR/.." && pwd -P)
CACHE=${DUALV_VM_CACHE:-$REPO/.vm-cache}
MUSL_TARGET=x86_64-unknown-linux-musl
VM_IFACE=vcan0
NATIVE_IFACE=${DUALV_VCAN_IFACE:-vcan0}
# The VM's host side (apt, kernel download, initramfs, qemu), shared with systemd-vm.sh;
# it also defines REQUIRED_MODULES and OPTIONAL_MODULES (the CAN modules, in load order).
# shellcheck source=scripts/vm-common.sh
. "$SCRIPT_DIR/vm-common.sh"

usage() {
    cat <<EOF
Usage:
  ${0##*/} [MODE] [OPTIONS] -- EXE [ARGS...] [--- EXE [ARGS...]]...
  ${0##*/} [MODE] [OPTIONS] --cargo "CARGO-TEST-ARGS"
  ${0##*/} --setup

Runs every test executable EXE (with its ARGS, plus the --args ones) with
DUALV_VCAN_IFACE set to a working virtual CAN interface, and exits 0 only if
every executable exits 0.

MODE
  --auto     (default) create/use vcan0 natively if possible, else use the VM
  --native   only natively; fail if vcan0 cannot be made
  --vm       only in the qemu VM (TCG; KVM if a quick probe shows it works)

OPTIONS
  --with FILE       copy FILE into the guest's /bin (natively: put it on PATH),
                    e.g. a dualvd binary the tests spawn; repeatable
  --tree DIR        VM only: copy the contents of DIR into the guest's root
                    (e.g. DIR/py/opt/x lands at /py/opt/x); repeatable
  --initrd CPIO     VM only: a prebuilt (cached) newc cpio archive loaded before
                    the run's own, e.g. a Python root filesystem under /py;
                    repeatable
  --args "A B ..."  arguments appended to every executable (split on spaces),
                    e.g. --args "--ignored --test-threads=1"
  --env NAME=VALUE  set in the tests' environment; repeatable
  --cargo "ARGS"    build with 'cargo test --no-run ARGS' (in the current
                    directory; for the VM with --target $MUSL_TARGET)
                    and run every test executable it lists
  --timeout SECS    wall-clock limit of the VM (default \${DUALV_VM_TIMEOUT:-900})
  --setup           install and download what the VM needs, then exit
  -h, --help        this text

For the VM the executables (and --with files) must be static: build them with
  cargo test --no-run --target $MUSL_TARGET
(dynamically linked ones get the libraries ldd lists copied in, with a warning).

Environment
  DUALV_VM_CACHE    download cache (default: <repo>/.vm-cache)
  DUALV_VM_ACCEL    auto (default) | tcg | kvm
  DUALV_VM_MEM      guest memory in MiB (default 1024)
  DUALV_VM_SMP      guest CPUs (default 2)
  DUALV_VM_KERNEL_PKG  Debian kernel package to boot (default: what
                    linux-image-amd64 depends on, resolved once and cached)
  DUALV_VM_KEEP=1   keep the VM work folder (initramfs, console log)
  DUALV_VM_PVH=0    boot the compressed bzImage instead of the unpacked vmlinux

Exit status: 0 all passed; 1 a test executable failed; 2 the vcan test
environment could not be set up (the message says why); 64 usage error.
EOF
}

log() { printf 'vcan-tests: %s\n' "$*" >&2; }
warn() { printf 'vcan-tests: warning: %s\n' "$*" >&2; }
die() {
    printf 'vcan-tests: error: %s\n' "$*" >&2
    [[ -z ${NATIVE_WHY:-} ]] || printf 'vcan-tests: (native vcan was not available either: %s)\n' "$NATIVE_WHY" >&2
    exit 2
}
usage_error() { printf 'vcan-tests: %s (see --help)\n' "$*" >&2; exit 64; }

# Quote one word for a POSIX shell (the guest's busybox sh).
shq() { local s=${1//\'/\'\\\'\'}; printf "'%s'" "$s"; }

# ---------------------------------------------------------------- arguments
MODE=auto
SETUP_ONLY=0
WITH=()
TREES=()
INITRDS=()
COMMON_ARGS=()
ENVS=()
CARGO_ARGS=
HAVE_CARGO=0
TIMEOUT=${DUALV_VM_TIMEOUT:-900}
EXES=()   # test executables
EXE_ARGS=() # per executable: its own arguments, each word quoted with shq

while (($#)); do
    case $1 in
        --auto | --native | --vm) MODE=${1#--}; shift ;;
        --setup) SETUP_ONLY=1; shift ;;
        --with) (($# >= 2)) || usage_error "--with needs a FILE"; WITH+=("$2"); shift 2 ;;
        --tree) (($# >= 2)) || usage_error "--tree needs a DIR"; TREES+=("$2"); shift 2 ;;
        --initrd) (($# >= 2)) || usage_error "--initrd needs a CPIO file"; INITRDS+=("$2"); shift 2 ;;
        --args) (($# >= 2)) || usage_error "--args needs a string"
            read -r -a _words <<<"$2"; COMMON_ARGS+=("${_words[@]}"); shift 2 ;;
        --env) (($# >= 2)) || usage_error "--env needs NAME=VALUE"
            [[ $2 =~ ^[A-Za-z_][A-Za-z0-9_]*= ]] || usage_error "--env wants NAME=VALUE, got '$2'"
            ENVS+=("$2"); shift 2 ;;
        --cargo) (($# >= 2)) || usage_error "--cargo needs a string (may be empty)"
            CARGO_ARGS=$2; HAVE_CARGO=1; shift 2 ;;
        --timeout) (($# >= 2)) && [[ $2 =~ ^[0-9]+$ ]] || usage_error "--timeout needs seconds"
            TIMEOUT=$2; shift 2 ;;
        -h | --help) usage; exit 0 ;;
        --) shift
            while (($#)); do
                [[ $1 != --- ]] || usage_error "'---' must be followed by an executable"
                EXES+=("$1"); shift
                _q=
                while (($#)) && [[ $1 != --- ]]; do _q+="$(shq "$1") "; shift; done
                EXE_ARGS+=("$_q")
                if (($#)); then shift; (($#)) || usage_error "'---' must be followed by an executable"; fi
            done ;;
        *) usage_error "unknown argument '$1'" ;;
    esac
done

if ((!SETUP_ONLY)); then
    ((${#EXES[@]} || HAVE_CARGO)) || usage_error "no test executable given"
    ((!(${#EXES[@]} && HAVE_CARGO))) || usage_error "give either executables after -- or --cargo, not both"
    for i in "${!EXES[@]}"; do
        e=${EXES[i]}
        [[ $e == /* ]] || e=$PWD/$e
        [[ -f $e && -x $e ]] || die "test executable '${EXES[i]}' does not exist or is not executable"
        EXES[i]=$e
    done
    for i in "${!WITH[@]}"; do
        w=${WITH[i]}
        [[ $w == /* ]] || w=$PWD/$w
        [[ -f $w ]] || die "--with file '${WITH[i]}' does not exist"
        WITH[i]=$w
    done
    for i in "${!TREES[@]}"; do
        [[ ${TREES[i]} == /* ]] || TREES[i]=$PWD/${TREES[i]}
        [[ -d ${TREES[i]} ]] || die "--tree folder '${TREES[i]}' does not exist"
    done
    for i in "${!INITRDS[@]}"; do
        [[ ${INITRDS[i]} == /* ]] || INITRDS[i]=$PWD/${INITRDS[i]}
        [[ -f ${INITRDS[i]} ]] || die "--initrd file '${INITRDS[i]}' does not exist"
    done
fi

WORK=
cleanup() {
    if [[ -n $WORK && -d $WORK ]]; then
        if [[ ${DUALV_VM_KEEP:-0} == 1 ]]; then log "work folder kept: $WORK"; else rm -rf -- "$WORK"; fi
    fi
}
trap cleanup EXIT
WORK=$(mktemp -d "${TMPDIR:-/tmp}/vcan-tests.XXXXXX")
chmod 711 "$WORK" # lets apt's _apt user reach the download folder inside

# ------------------------------------------------------------------ native
SUDO=()
NATIVE_WHY=
RESULT=2

as_root() { "${SUDO[@]}" "$@"; }

# Make $NATIVE_IFACE exist and be up. Returns 1 with NATIVE_WHY set if it cannot.
native_setup() {
    if ! command -v ip >/dev/null; then NATIVE_WHY="no 'ip' command (install iproute2)"; return 1; fi
    if ((EUID != 0)); then
        if command -v sudo >/dev/null && sudo -n true 2>/dev/null; then SUDO=(sudo -n); fi
    fi
    local out
    if ! ip link show dev "$NATIVE_IFACE" >/dev/null 2>&1; then
        if ((EUID != 0)) && ((${#SUDO[@]} == 0)); then
            NATIVE_WHY="$NATIVE_IFACE does not exist and creating it needs root (or password-less sudo)"
            return 1
        fi
        if command -v modprobe >/dev/null; then as_root modprobe vcan 2>/dev/null || true; fi
        if ! out=$(as_root ip link add dev "$NATIVE_IFACE" type vcan 2>&1); then
            NATIVE_WHY="'ip link add dev $NATIVE_IFACE type vcan' failed: ${out:-no message}"
            [[ $out == *"Unknown device type"* ]] && NATIVE_WHY+=" (this kernel has no vcan: CONFIG_CAN_VCAN unset or module missing)"
            return 1
        fi
        log "created $NATIVE_IFACE (left in place for later runs)"
    fi
    out=$(ip -d link show dev "$NATIVE_IFACE" 2>&1 || true)
    if [[ $out != *link/can* ]]; then
        NATIVE_WHY="$NATIVE_IFACE exists but is not a CAN interface (ip link shows no link/can)"
        return 1
    fi
    if ! [[ $out =~ [\<,]UP[,\>] ]]; then
        if ! out=$(as_root ip link set up "$NATIVE_IFACE" 2>&1); then
            NATIVE_WHY="'ip link set up $NATIVE_IFACE' failed: $out"
            return 1
        fi
    fi
    # Raw sockets autoload can-raw via its module alias; load it up front anyway.
    if command -v modprobe >/dev/null; then as_root modprobe can-raw 2>/dev/null || true; fi
    return 0
}

run_native() {
    local bindir=$WORK/bin i rc failed=0 passed=0 w
    mkdir -p "$bindir"
    for w in "${WITH[@]}"; do ln -sf -- "$w" "$bindir/${w##*/}"; done
    for i in "${!EXES[@]}"; do
        local -a args=()
        eval "args=(${EXE_ARGS[i]})"
        args+=("${COMMON_ARGS[@]}")
        log "running ${EXES[i]##*/} ${args[*]}"
        set +e
        env PATH="$bindir:$PATH" DUALV_VCAN_IFACE="$NATIVE_IFACE" "${ENVS[@]}" "${EXES[i]}" "${args[@]}" </dev/null
        rc=$?
        set -e
        if ((rc == 0)); then
            passed=$((passed + 1)); log "PASS ${EXES[i]##*/}"
        else
            failed=$((failed + 1)); log "FAIL ${EXES[i]##*/} (exit $rc)"
        fi
    done
    log "native on $NATIVE_IFACE: $passed test executable(s) passed, $failed failed"
    RESULT=$((failed == 0 ? 0 : 1))
}

# --------------------------------------------------------------------- VM
# (apt_install, ensure_tools, ensure_kernel, ensure_vmlinux, add_busybox, add_libs,
# pack_initrd, qemu_base, choose_accel, run_qemu: scripts/vm-common.sh)


# Everything the VM needs, under a lock so parallel runs share one cache safely.
prepare_vm() {
    mkdir -p "$CACHE/kernel" || die "cannot create the cache folder $CACHE"
    exec 9>"$CACHE/.lock"
    flock 9
    # For building the tests for musl: crates with C parts (e.g. alloca, which
    # criterion pulls in) need a musl C compiler; cc-rs looks for x86_64-linux-musl-gcc.
    ensure_tools x86_64-linux-musl-gcc:musl-tools
    ensure_kernel
    ensure_vmlinux
    ensure_musl_target
    choose_accel
    exec 9>&-
}

run_vm() {
    local root=$WORK/root i name token n=${#EXES[@]} failed_lines
    token=$(od -An -N6 -tx1 /dev/urandom | tr -d ' \n')
    mkdir -p "$root"/{proc,sys,dev,tmp,root,etc,tests,lib/modules}
    add_busybox "$root"
    cp -- "$KDIR"/modules/*.ko "$root/lib/modules/"
    printf 'root:x:0:0:root:/root:/bin/sh\n' >"$root/etc/passwd"
    printf 'root:x:0:\n' >"$root/etc/group"
    printf '127.0.0.1 localhost\n::1 localhost\n' >"$root/etc/hosts"
    local w
    for w in "${WITH[@]}"; do
        cp -- "$w" "$root/bin/${w##*/}"; chmod 755 "$root/bin/${w##*/}"
        add_libs "$root" "$w"
    done
    for w in "${TREES[@]}"; do cp -a -- "$w"/. "$root"/; done

    local init=$root/init m e
    {
        cat <<EOF
#!/bin/sh
# Generated by scripts/vcan-tests.sh: guest side of one vcan test run.
export PATH=/bin:/sbin:/usr/bin:/usr/sbin HOME=/root TMPDIR=/tmp TERM=dumb RUST_BACKTRACE=1
TOKEN=$token
report() { # \$1: byte for isa-debug-exit; qemu exits with (byte << 1) | 1
    printf "\\\\\$(printf %03o "\$1")" | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
    sleep 1; echo "DUALV-VM: isa-debug-exit did not stop qemu; powering off"; poweroff -f
}
fatal() { echo "DUALV-VM-SETUP-FAILED: \$*"; echo "DUALV-VM-RESULT \$TOKEN fail setup"; report 127; }
mount -t proc proc /proc || fatal "mount /proc"
mount -t sysfs sys /sys || fatal "mount /sys"
mount -t devtmpfs dev /dev || fatal "mount /dev"
mkdir -p /dev/pts /dev/shm
mount -t devpts devpts /dev/pts
mount -t tmpfs shm /dev/shm
mount -t tmpfs tmp /tmp || fatal "mount /tmp"
EOF
        for m in "${REQUIRED_MODULES[@]}"; do
            echo "insmod /lib/modules/${m##*/}.ko || fatal 'insmod ${m##*/}.ko'"
        done
        for m in "${OPTIONAL_MODULES[@]}"; do
            [[ -f $KDIR/modules/${m##*/}.ko ]] || continue
            echo "insmod /lib/modules/${m##*/}.ko 2>/dev/null || echo 'DUALV-VM: optional module ${m##*/}.ko did not load'"
        done
        cat <<EOF
ip link set up dev lo
ip link add dev $VM_IFACE type vcan || fatal "ip link add dev $VM_IFACE type vcan"
ip link set up dev $VM_IFACE || fatal "ip link set up $VM_IFACE"
export DUALV_VCAN_IFACE=$VM_IFACE
# The guest CPU is emulated: tests that need a host able to keep real time adapt (and say so).
export DUALV_VCAN_EMULATED_CPU=1
EOF
        for e in "${ENVS[@]}"; do echo "export $(shq "$e")"; done
        cat <<'EOF'
echo "DUALV-VM-READY kernel $(uname -r), $(nproc) CPU(s), $DUALV_VCAN_IFACE up after $(cut -d" " -f1 /proc/uptime) s"
failed=0
run() { # $1 name, then the command
    name=$1; shift
    echo "DUALV-VM-TEST-START $name"
    (cd /tmp && exec "$@" </dev/null)
    rc=$?
    if [ "$rc" -eq 0 ]; then echo "DUALV-VM-TEST pass $name"
    else echo "DUALV-VM-TEST fail $name (exit $rc)"; failed=$((failed + 1)); fi
}
EOF
        for i in "${!EXES[@]}"; do
            name=$(printf '%02d-%s' "$((i + 1))" "${EXES[i]##*/}")
            cp -- "${EXES[i]}" "$root/tests/$name"
            add_libs "$root" "${EXES[i]}"
            local common=
            for a in "${COMMON_ARGS[@]}"; do common+="$(shq "$a") "; done
            echo "run $(shq "$name") $(shq "/tests/$name") ${EXE_ARGS[i]}$common"
        done
        cat <<'EOF'
if [ "$failed" -eq 0 ]; then
    echo "DUALV-VM-RESULT $TOKEN pass"
    report 0
else
    echo "DUALV-VM-RESULT $TOKEN fail $failed"
    [ "$failed" -gt 126 ] && failed=126
    report "$failed"
fi
EOF
    } >"$init"
    chmod 755 "$init"
    pack_initrd "$root" "$WORK/initrd.cpio"
    if ((${#INITRDS[@]})); then
        # The kernel unpacks concatenated newc archives into one tmpfs, later files winning.
        cat -- "${INITRDS[@]}" "$WORK/initrd.cpio" >"$WORK/initrd-all.cpio" || die "joining the initramfs archives failed"
        mv -- "$WORK/initrd-all.cpio" "$WORK/initrd.cpio"
    fi
    log "initramfs: $(du -h "$WORK/initrd.cpio" | cut -f1) with $n test executable(s); booting $(cat "$KDIR/release") under ${ACCEL^^} (timeout ${TIMEOUT}s)"
    log "---------------------------------------------------------------- guest console"

    qemu_base "$ACCEL"
    local console=$WORK/console.log rc
    run_qemu "$WORK/initrd.cpio" "$TIMEOUT" "$console"
    rc=$QEMU_RC
    log "---------------------------------------------------------------- end of console ($QEMU_SECONDS s)"

    local marker_pass=0 marker_fail=0
    grep -qx "DUALV-VM-RESULT $token pass" "$console" && marker_pass=1
    grep -q "^DUALV-VM-RESULT $token fail" "$console" && marker_fail=1
    failed_lines=$(grep '^DUALV-VM-TEST fail ' "$console" | sed 's/^DUALV-VM-TEST fail /  /' || true)

    if ((rc == 1 && marker_pass)); then
        log "VM: all $n test executable(s) passed"
        RESULT=0
        return 0
    fi
    if ((rc == 124 || rc == 137)); then
        die "VM timed out after ${TIMEOUT}s (raise --timeout; the console above shows where it stopped)"
    fi
    if ((marker_fail)) && grep -q "^DUALV-VM-RESULT $token fail setup" "$console"; then
        die "the guest could not set up $VM_IFACE: $(grep '^DUALV-VM-SETUP-FAILED' "$console" | head -n1)"
    fi
    if ((marker_fail)) && ((rc > 1 && rc % 2 == 1)); then
        log "VM: $(((rc - 1) / 2)) of $n test executable(s) failed:"
        [[ -z $failed_lines ]] || printf '%s\n' "$failed_lines" >&2
        RESULT=1
        return 0
    fi
    if ((rc == 0)); then
        die "the guest stopped without reporting a result (kernel panic or /init died: see the console above)"
    fi
    if ((rc == 1)); then
        die "qemu reported success but the console has no pass marker for this run: treating it as a failure"
    fi
    die "qemu failed (exit $rc) before the guest reported a result"
}

# cargo test --no-run: build, then keep the test executables (profile.test).
cargo_build() { # $1: target triple or empty
    local -a cargs=()
    read -r -a cargs <<<"$CARGO_ARGS"
    [[ -z $1 || " ${cargs[*]} " == *" --target "* || " ${cargs[*]} " == *" --target="* ]] || cargs+=(--target "$1")
    log "cargo test --no-run --message-format=json-render-diagnostics ${cargs[*]}"
    local json=$WORK/cargo.json exe
    cargo test --no-run --message-format=json-render-diagnostics "${cargs[@]}" >"$json" || die "cargo build of the tests failed"
    while read -r exe; do
        [[ -n $exe ]] && EXES+=("$exe") && EXE_ARGS+=("")
    done < <(grep '"reason":"compiler-artifact"' "$json" | grep -E '"profile":\{[^}]*"test":true' |
        sed -n 's/.*"executable":"\([^"]*\)".*/\1/p')
    ((${#EXES[@]})) || die "cargo listed no test executable for: cargo test ${cargs[*]}"
    log "${#EXES[@]} test executable(s): ${EXES[*]##*/}"
}

# ------------------------------------------------------------------- main
if ((SETUP_ONLY)); then
    prepare_vm
    log "ready: kernel $(cat "$KDIR/release") in $KDIR, accelerator ${ACCEL}, cache $CACHE"
    exit 0
fi

case $MODE in
    native)
        if ! native_setup; then why=$NATIVE_WHY; NATIVE_WHY=; die "native vcan is not available: $why"; fi
        ;;
    auto)
        if native_setup; then MODE=native; else
            log "native vcan not available ($NATIVE_WHY); using the VM"
            MODE=vm
        fi
        ;;
esac

if [[ $MODE == native ]]; then
    log "running natively on $NATIVE_IFACE"
    ((!HAVE_CARGO)) || cargo_build ""
    NATIVE_WHY=
    run_native
    exit "$RESULT"
fi

prepare_vm
((!HAVE_CARGO)) || cargo_build "$MUSL_TARGET"
run_vm
exit "$RESULT"
