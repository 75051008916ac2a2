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
# Loaded in this order (dependencies first); every one must load.
REQUIRED_MODULES=(drivers/net/can/dev/can-dev drivers/net/can/vcan net/can/can net/can/can-raw)
# Loaded after them if present; a failure is only reported.
OPTIONAL_MODULES=(net/can/can-bcm net/can/can-gw net/can/can-isotp drivers/net/can/vxcan)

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
APT_UPDATED=0
apt_update_once() {
    ((APT_UPDATED)) && return 0
    command -v apt-get >/dev/null || die "apt-get not found: the VM path needs a Debian-based host (or install qemu-system-x86 and busybox-static by hand)"
    ((EUID == 0)) || die "need root to run apt-get (run as root, or install qemu-system-x86 busybox-static and run --setup once as root)"
    log "apt-get update"
    apt-get -o DPkg::Lock::Timeout=300 update -qq >&2 || die "apt-get update failed"
    APT_UPDATED=1
}

apt_install() {
    apt_update_once
    log "installing $*"
    if ! DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300 install -y -qq --no-install-recommends "$@" \
        >"$WORK/apt.log" 2>&1; then
        tail -n 30 "$WORK/apt.log" >&2
        die "apt-get install $* failed"
    fi
}

is_static() { # no shared libraries according to ldd (also true for scripts)
    local out
    out=$(LC_ALL=C ldd "$1" 2>/dev/null || true)
    [[ $out != *"=>"* && $out != *ld-linux* ]]
}

BUSYBOX=
ensure_tools() {
    local missing=()
    command -v qemu-system-x86_64 >/dev/null || missing+=(qemu-system-x86)
    BUSYBOX=/bin/busybox
    [[ -x $BUSYBOX ]] && is_static "$BUSYBOX" || missing+=(busybox-static)
    # For building the tests for musl: crates with C parts (e.g. alloca, which
    # criterion pulls in) need a musl C compiler; cc-rs looks for x86_64-linux-musl-gcc.
    command -v x86_64-linux-musl-gcc >/dev/null || missing+=(musl-tools)
    for t in timeout sed flock dpkg-deb tar od; do command -v "$t" >/dev/null || die "'$t' not found on this host"; done
    if ((${#missing[@]})); then apt_install "${missing[@]}"; fi
    command -v qemu-system-x86_64 >/dev/null || die "qemu-system-x86_64 still missing after installing qemu-system-x86"
    is_static "$BUSYBOX" || die "$BUSYBOX is not statically linked even after installing busybox-static"
}

ensure_musl_target() {
    command -v rustup >/dev/null || { warn "no rustup: cannot add the $MUSL_TARGET target (the executables must be built for it)"; return 0; }
    local installed
    installed=$(cd "$REPO" && rustup target list --installed 2>/dev/null || true)
    if [[ $'\n'$installed$'\n' != *$'\n'$MUSL_TARGET$'\n'* ]]; then
        log "rustup target add $MUSL_TARGET"
        (cd "$REPO" && rustup target add "$MUSL_TARGET" >&2) || die "rustup target add $MUSL_TARGET failed"
    fi
}

KDIR=
ensure_kernel() {
    local pkg=${DUALV_VM_KERNEL_PKG:-}
    if [[ -z $pkg && -f $CACHE/kernel/current/.ready ]]; then
        KDIR=$CACHE/kernel/current
        return 0
    fi
    if [[ -z $pkg ]]; then
        apt_update_once
        pkg=$(apt-cache depends linux-image-amd64 2>/dev/null | sed -n 's/^ *Depends: \(linux-image-[0-9][^ ]*\).*/\1/p' | head -n1)
        [[ -n $pkg ]] || die "cannot resolve the kernel: 'apt-cache depends linux-image-amd64' names no linux-image-<version> package (not a Debian host? set DUALV_VM_KERNEL_PKG)"
    fi
    KDIR=$CACHE/kernel/$pkg
    if [[ ! -f $KDIR/.ready ]]; then
        local debs=$CACHE/debs deb
        mkdir -p "$debs"
        deb=$(ls -1 "$debs/${pkg}"_*.deb 2>/dev/null | tail -n1 || true)
        if [[ -z $deb ]]; then
            apt_update_once
            log "downloading $pkg (about 70 MB) into $debs"
            local dl=$WORK/dl
            mkdir -p "$dl"
            # apt fetches as user _apt when it can write there; keeps the log clean.
            if id _apt >/dev/null 2>&1; then chown _apt "$dl" 2>/dev/null || true; fi
            (cd "$dl" && apt-get download "$pkg" >&2) || die "apt-get download $pkg failed"
            deb=$(ls -1 "$dl"/*.deb | head -n1)
            mv -- "$deb" "$debs/"
            deb=$debs/${deb##*/}
        fi
        log "unpacking kernel and CAN modules from ${deb##*/}"
        local x=$WORK/kx
        mkdir -p "$x"
        dpkg-deb --fsys-tarfile "$deb" |
            tar -x -C "$x" --wildcards --no-anchored './boot/vmlinuz-*' './boot/config-*' '*/kernel/net/can/*' '*/kernel/drivers/net/can/*' ||
            die "unpacking $deb failed"
        local vmlinuz config
        vmlinuz=$(ls -1 "$x"/boot/vmlinuz-* 2>/dev/null | head -n1 || true)
        config=$(ls -1 "$x"/boot/config-* 2>/dev/null | head -n1 || true)
        [[ -n $vmlinuz ]] || die "$pkg has no /boot/vmlinuz-*"
        if [[ -n $config ]] && ! grep -qE '^CONFIG_CAN_VCAN=[my]' "$config"; then
            die "$pkg is built without vcan (CONFIG_CAN_VCAN unset); linux-image-cloud-amd64 is such a kernel: use linux-image-<version>-amd64"
        fi
        local stage=$KDIR.tmp.$$ m f
        rm -rf -- "$stage"; mkdir -p "$stage/modules"
        cp -- "$vmlinuz" "$stage/vmlinuz"
        [[ -z $config ]] || cp -- "$config" "$stage/config"
        for m in "${REQUIRED_MODULES[@]}" "${OPTIONAL_MODULES[@]}"; do
            f=$(find "$x" -path "*/kernel/$m.ko*" | head -n1)
            if [[ -z $f ]]; then
                for r in "${REQUIRED_MODULES[@]}"; do [[ $r != "$m" ]] || die "$pkg has no module $m.ko"; done
                continue
            fi
            case $f in
                *.ko) cp -- "$f" "$stage/modules/${m##*/}.ko" ;;
                *.ko.xz) "$BUSYBOX" unxz -c "$f" >"$stage/modules/${m##*/}.ko" ;;
                *.ko.gz) gzip -dc "$f" >"$stage/modules/${m##*/}.ko" ;;
                *.ko.zst) command -v zstd >/dev/null || apt_install zstd
                    zstd -qdc "$f" >"$stage/modules/${m##*/}.ko" ;;
                *) die "unknown module file $f" ;;
            esac
        done
        basename -- "$vmlinuz" | sed 's/^vmlinuz-//' >"$stage/release"
        touch "$stage/.ready"
        rm -rf -- "$KDIR"; mv -- "$stage" "$KDIR"
        rm -rf -- "$x"
    fi
    if [[ -z ${DUALV_VM_KERNEL_PKG:-} ]]; then ln -sfn -- "$pkg" "$CACHE/kernel/current"; fi
}

# Under TCG the bzImage's own xz decompressor takes about 5 s of every boot. Unpack
# the ELF vmlinux once; qemu boots it directly through its PVH entry point.
ensure_vmlinux() {
    [[ ${DUALV_VM_PVH:-1} == 1 ]] || return 0
    [[ ! -f $KDIR/vmlinux && ! -f $KDIR/.no-pvh ]] || return 0
    local off tmp=$KDIR/vmlinux.tmp.$$
    if grep -qE '^CONFIG_PVH=y' "$KDIR/config" 2>/dev/null &&
        off=$(LC_ALL=C grep -obUaP '\xfd7zXZ\x00' "$KDIR/vmlinuz" 2>/dev/null | head -n1 | cut -d: -f1) && [[ -n $off ]]; then
        if command -v xz >/dev/null; then
            tail -c +"$((off + 1))" "$KDIR/vmlinuz" | xz -dcq >"$tmp" 2>/dev/null || true
        else
            tail -c +"$((off + 1))" "$KDIR/vmlinuz" | "$BUSYBOX" unxz -c >"$tmp" 2>/dev/null || true
        fi
        if [[ $(head -c 4 "$tmp" 2>/dev/null | od -An -tx1 | tr -d ' \n') == 7f454c46 ]]; then
            mv -- "$tmp" "$KDIR/vmlinux"
            return 0
        fi
    fi
    rm -f -- "$tmp"
    log "could not unpack an ELF vmlinux with a PVH entry from the kernel; booting the bzImage (about 5 s slower under TCG)"
    touch "$KDIR/.no-pvh"
}

# Lay out busybox and its applet links under $1.
add_busybox() {
    local root=$1 app
    mkdir -p "$root"/{bin,sbin,usr/bin,usr/sbin}
    cp -- "$BUSYBOX" "$root/bin/busybox"
    while read -r app; do
        [[ -n $app && ${app##*/} != busybox && ! -e $root/$app ]] || continue
        ln -s /bin/busybox "$root/$app"
    done < <("$BUSYBOX" --list-full)
}

# Copy the libraries a dynamically linked file needs (only for non-static ones).
add_libs() {
    local root=$1 file=$2 lib
    is_static "$file" && return 0
    warn "${file##*/} is dynamically linked: copying the libraries ldd lists (build with --target $MUSL_TARGET to avoid this)"
    while read -r lib; do
        [[ -n $lib && -e $lib ]] || continue
        mkdir -p "$root/$(dirname -- "$lib")"
        cp -L --no-clobber -- "$lib" "$root/$lib"
    done < <(ldd "$file" | sed -n 's/.*=> \(\/[^ ]*\).*/\1/p; s/^[[:space:]]*\(\/[^ ]*\) (0x.*/\1/p')
}

# Uncompressed on purpose: under TCG the guest's gunzip of a 60 MB initramfs costs
# seconds, loading the plain cpio costs nothing (memory: twice its size at boot).
pack_initrd() { # $1 root dir, $2 output file
    (cd "$1" && find . -mindepth 1 | LC_ALL=C sort | "$BUSYBOX" cpio -o -H newc 2>/dev/null) >"$2" ||
        die "packing the initramfs failed"
}

# Arguments for qemu besides the initrd: kernel, machine, console, exit device.
qemu_base() { # $1 accel (tcg|kvm)
    local -a cpu=(-cpu max)
    KERNEL_IMAGE=$KDIR/vmlinuz
    [[ ${DUALV_VM_PVH:-1} != 1 || ! -f $KDIR/vmlinux ]] || KERNEL_IMAGE=$KDIR/vmlinux
    [[ $1 == kvm ]] && cpu=(-cpu host)
    # shellcheck disable=SC2054 # the commas belong to qemu option values
    QEMU=(qemu-system-x86_64 -accel "$1" "${cpu[@]}" -smp "${DUALV_VM_SMP:-2}" -m "${DUALV_VM_MEM:-1024}"
        -nodefaults -no-user-config -display none -monitor none -serial stdio -no-reboot
        -device isa-debug-exit,iobase=0xf4,iosize=0x04
        -kernel "$KERNEL_IMAGE" -append "console=ttyS0 quiet panic=-1")
}

ACCEL=
choose_accel() {
    ACCEL=${DUALV_VM_ACCEL:-auto}
    case $ACCEL in tcg | kvm) return 0 ;; auto) ;; *) die "DUALV_VM_ACCEL must be auto, tcg or kvm, not '$ACCEL'" ;; esac
    ACCEL=tcg
    [[ -r /dev/kvm && -w /dev/kvm ]] || return 0
    local key result probe_file=$CACHE/kvm-probe
    key="$(uname -r) $(qemu-system-x86_64 --version | head -n1 | tr -s ' ' '_') $(cat "$KDIR/release")"
    if [[ -f $probe_file ]] && [[ $(head -n1 "$probe_file") == "$key" ]]; then
        ACCEL=$(sed -n 2p "$probe_file")
        [[ $ACCEL == kvm ]] || ACCEL=tcg
        return 0
    fi
    log "probing KVM (15 s at most; the result is cached in $probe_file)"
    local p=$WORK/probe
    mkdir -p "$p/root"/{proc,dev}
    add_busybox "$p/root"
    cat >"$p/root/init" <<'EOF'
#!/bin/sh
mount -t devtmpfs dev /dev
echo DUALV-KVM-PROBE-OK
printf '\000' | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
poweroff -f
EOF
    chmod 755 "$p/root/init"
    pack_initrd "$p/root" "$p/initrd.cpio"
    qemu_base kvm
    local rc=0
    timeout -k 5 15 "${QEMU[@]}" -initrd "$p/initrd.cpio" </dev/null >"$p/console.log" 2>&1 || rc=$?
    if ((rc == 1)) && grep -q DUALV-KVM-PROBE-OK "$p/console.log"; then result=kvm; else result=tcg; fi
    log "KVM probe: $([[ $result == kvm ]] && echo "works, using KVM" || echo "no answer (qemu exit $rc), using TCG")"
    printf '%s\n%s\n' "$key" "$result" >"$probe_file"
    ACCEL=$result
}

# Everything the VM needs, under a lock so parallel runs share one cache safely.
prepare_vm() {
    mkdir -p "$CACHE/kernel" || die "cannot create the cache folder $CACHE"
    exec 9>"$CACHE/.lock"
    flock 9
    ensure_tools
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
    log "initramfs: $(du -h "$WORK/initrd.cpio" | cut -f1) with $n test executable(s); booting $(cat "$KDIR/release") under ${ACCEL^^} (timeout ${TIMEOUT}s)"
    log "---------------------------------------------------------------- guest console"

    qemu_base "$ACCEL"
    local console=$WORK/console.log rc t0=$SECONDS
    set +e
    timeout -k 10 "$TIMEOUT" "${QEMU[@]}" -initrd "$WORK/initrd.cpio" </dev/null | sed -u 's/\r$//' | tee "$console"
    rc=${PIPESTATUS[0]}
    set -e
    log "---------------------------------------------------------------- end of console ($((SECONDS - t0)) s)"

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
