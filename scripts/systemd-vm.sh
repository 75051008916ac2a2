#!/usr/bin/env bash
# Boot a throw-away qemu VM with a real systemd as PID 1 (a minimal Debian root
# filesystem, built once with mmdebstrap and cached), copy in binaries, the unit files
# of systemd/, the shipped configurations and an in-guest test script, run that script
# as root in a systemd unit after boot, and report its result to the host.
#
# See scripts/README-systemd-vm.md. Run with --help for usage.
set -euo pipefail

SCRIPT_DIR=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
REPO=$(cd -- "$SCRIPT_DIR/.." && pwd -P)
CACHE=${DUALV_VM_CACHE:-$REPO/.vm-cache}
MUSL_TARGET=x86_64-unknown-linux-musl
PROG=systemd-vm
# Where the guest finds this run's files (also in the test's environment as
# DUALV_VM_PAYLOAD): bin/ (the --with files, first on the test's PATH), repo/systemd/,
# repo/config/ (copies of the repository's folders), tests/ (the test script).
GUEST_PAYLOAD=/opt/dualv-vm
DEFAULT_TEST=$REPO/tests/systemd-vm/check-unit.sh

# shellcheck source=scripts/vm-common.sh
. "$SCRIPT_DIR/vm-common.sh"

# ----------------------------------------------------------- the root filesystem
# Bump when the recipe below changes in a way the hash of its text does not catch.
ROOTFS_RECIPE=1
SUITE=${DUALV_VM_SUITE:-bookworm}
MIRROR=${DUALV_VM_MIRROR:-http://deb.debian.org/debian}
SECURITY_MIRROR=${DUALV_VM_SECURITY_MIRROR:-http://deb.debian.org/debian-security}
# On top of the Essential set (variant "essential": no apt, no docs): systemd (PID 1,
# journald, systemctl, systemd-analyze, systemd-sysusers), kmod (modprobe of the CAN
# modules), iproute2 (ip link add ... type vcan). mawk and util-linux (setpriv) come
# with the Essential set.
ROOTFS_PACKAGES=(systemd kmod iproute2)
# Units a test VM does not need; masked so that boot is shorter and quiet. No getty
# (nobody logs in; a login prompt would mix into the test output), no logind (no
# D-Bus in the image), no first-boot prompts, no timers, no utmp, no journal flush
# (the journal is volatile), no modprobe of configfs/dm_mod/fuse/loop/drm (each unit
# costs 1-2 s of emulated CPU at boot; their mounts are skipped by their conditions).
MASKED_UNITS=(getty.target getty@tty1.service serial-getty@ttyS0.service console-getty.service
    systemd-firstboot.service systemd-logind.service systemd-pstore.service
    proc-sys-fs-binfmt_misc.automount dpkg-db-backup.timer fstrim.timer e2scrub_all.timer
    e2scrub_reap.service apt-daily.timer apt-daily-upgrade.timer
    systemd-journal-flush.service systemd-update-utmp.service systemd-update-utmp-runlevel.service
    modprobe@configfs.service modprobe@dm_mod.service modprobe@fuse.service modprobe@loop.service
    modprobe@drm.service modprobe@efi_pstore.service)

usage() {
    cat <<EOF
Usage:
  ${0##*/} [OPTIONS] [--test FILE]
  ${0##*/} --setup [--rebuild]

Boots a qemu VM (TCG; KVM if a quick probe shows it works) whose PID 1 is Debian's
systemd, with this repository's systemd/ unit files, config/*.toml and the --with
files copied in, runs the test script FILE (default:
tests/systemd-vm/check-unit.sh) as root from a systemd unit once the boot has
finished, streams the guest console to stdout, and exits 0 only if the script
exited 0. The guest then powers off (qemu's isa-debug-exit).

OPTIONS
  --test FILE       the in-guest test script (bash or POSIX sh; run as root,
                    in $GUEST_PAYLOAD/tests/, with the environment below)
  --with FILE       copy FILE into the guest's $GUEST_PAYLOAD/bin, which is first
                    on the test's PATH (static musl builds, e.g.
                    target/$MUSL_TARGET/release/dualvd); repeatable
  --env NAME=VALUE  set in the test's environment; repeatable
  --timeout SECS    wall-clock limit of the VM (default \${DUALV_VM_TIMEOUT:-600});
                    the guest stops the test 20 s before it to print diagnostics
  --setup           install the host tools, download the kernel, build (or reuse)
                    the cached root filesystem, then exit
  --rebuild         build the root filesystem again even if one is cached
  -h, --help        this text

The test's environment: DUALV_VM_PAYLOAD=$GUEST_PAYLOAD, DUALV_VM_REPO
($GUEST_PAYLOAD/repo: systemd/, config/), DUALV_VM=1, the --env values.

Environment
  DUALV_VM_CACHE    cache folder (default: <repo>/.vm-cache, shared with vcan-tests.sh)
  DUALV_VM_ACCEL    auto (default) | tcg | kvm
  DUALV_VM_MEM      guest memory in MiB (default 1024)
  DUALV_VM_SMP      guest CPUs (default 2)
  DUALV_VM_SUITE    Debian suite of the root filesystem (default bookworm)
  DUALV_VM_MIRROR, DUALV_VM_SECURITY_MIRROR   Debian mirrors for mmdebstrap
  DUALV_VM_KERNEL_PKG  Debian kernel package to boot (see vcan-tests.sh --help)
  DUALV_VM_KEEP=1   keep the VM work folder (initramfs, console log)
  DUALV_VM_APPEND   more kernel arguments, e.g. systemd.log_level=debug

Exit status: 0 the test passed; 1 the test failed (it printed why); 2 the VM could
not be prepared, did not boot systemd, timed out, or reported no result for this
run; 64 usage error.
EOF
}

log() { printf '%s: %s\n' "$PROG" "$*" >&2; }
warn() { printf '%s: warning: %s\n' "$PROG" "$*" >&2; }
die() { printf '%s: error: %s\n' "$PROG" "$*" >&2; exit 2; }
usage_error() { printf '%s: %s (see --help)\n' "$PROG" "$*" >&2; exit 64; }

# ---------------------------------------------------------------- arguments
TEST=$DEFAULT_TEST
WITH=()
ENVS=()
TIMEOUT=${DUALV_VM_TIMEOUT:-600}
SETUP_ONLY=0
REBUILD=0
while (($#)); do
    case $1 in
        --test) (($# >= 2)) || usage_error "--test needs a FILE"; TEST=$2; shift 2 ;;
        --with) (($# >= 2)) || usage_error "--with needs a FILE"; WITH+=("$2"); shift 2 ;;
        --env) (($# >= 2)) || usage_error "--env needs NAME=VALUE"
            [[ $2 =~ ^[A-Za-z_][A-Za-z0-9_]*= && $2 != *$'\n'* ]] || usage_error "--env wants NAME=VALUE (one line), got '$2'"
            ENVS+=("$2"); shift 2 ;;
        --timeout) if (($# < 2)) || ! [[ $2 =~ ^[0-9]+$ ]] || (($2 < 60)); then usage_error "--timeout needs seconds (at least 60)"; fi
            TIMEOUT=$2; shift 2 ;;
        --setup) SETUP_ONLY=1; shift ;;
        --rebuild) REBUILD=1; shift ;;
        -h | --help) usage; exit 0 ;;
        *) usage_error "unknown argument '$1'" ;;
    esac
done
if ((!SETUP_ONLY)); then
    [[ $TEST == /* ]] || TEST=$PWD/$TEST
    [[ -f $TEST && -r $TEST ]] || die "test script '$TEST' does not exist"
    for i in "${!WITH[@]}"; do
        w=${WITH[i]}
        [[ $w == /* ]] || w=$PWD/$w
        [[ -f $w ]] || die "--with file '${WITH[i]}' does not exist"
        WITH[i]=$w
    done
fi

WORK=
STAGE= # a half-built image in the cache, removed if the build fails
cleanup() {
    [[ -z $STAGE ]] || rm -rf -- "$STAGE"
    if [[ -n $WORK && -d $WORK ]]; then
        if [[ ${DUALV_VM_KEEP:-0} == 1 ]]; then log "work folder kept: $WORK"; else rm -rf -- "$WORK"; fi
    fi
}
trap cleanup EXIT
WORK=$(mktemp -d "${TMPDIR:-/tmp}/systemd-vm.XXXXXX")
chmod 711 "$WORK" # lets apt's _apt user reach the download folder inside

# --------------------------------------------------------------- root filesystem
# Everything of the image that is not in mmdebstrap's package set: written into the
# unpacked tree by the host (no chroot needed except for depmod and sysusers).
# Its text is part of the cache key, so editing it rebuilds the image.
customize_rootfs() { # $1 root dir, $2 kernel release
    local root=$1 rel=$2 u m f
    # A fixed machine id: not a "first boot" (no systemd-firstboot, no presets run),
    # the same journal directory name on every run.
    printf 'd1a1f00dd1a1f00dd1a1f00dd1a1f00d\n' >"$root/etc/machine-id"
    printf 'dualv-vm\n' >"$root/etc/hostname"
    printf '127.0.0.1 localhost\n127.0.1.1 dualv-vm\n::1 localhost\n' >"$root/etc/hosts"
    rm -rf -- "$root/etc/systemd/system/getty.target.wants"
    for u in "${MASKED_UNITS[@]}"; do ln -sfn /dev/null "$root/etc/systemd/system/$u"; done
    ln -sfn /lib/systemd/system/multi-user.target "$root/etc/systemd/system/default.target"
    # Journal in memory only (/run/log/journal); no flush to /var.
    mkdir -p "$root/etc/systemd/journald.conf.d"
    printf '[Journal]\nStorage=volatile\nRuntimeMaxUse=64M\n' >"$root/etc/systemd/journald.conf.d/dualv-vm.conf"
    # The CAN modules, where modprobe finds them (for vcan inside this VM).
    for m in "${REQUIRED_MODULES[@]}" "${OPTIONAL_MODULES[@]}"; do
        f=$KDIR/modules/${m##*/}.ko
        [[ -f $f ]] || continue
        mkdir -p "$root/usr/lib/modules/$rel/kernel/$(dirname -- "$m")"
        cp -- "$f" "$root/usr/lib/modules/$rel/kernel/$m.ko"
    done
    # (No modules.order/builtin in the cache: empty ones keep depmod quiet.)
    touch "$root/usr/lib/modules/$rel"/modules.{order,builtin,builtin.modinfo}
    chroot "$root" /sbin/depmod -a "$rel" || die "depmod in the image failed"
    # Two users for permission checks: 'operator' (the test adds it to group dualv
    # once the project's sysusers snippet has created that group) and 'outsider'.
    cat >"$root/usr/lib/sysusers.d/dualv-vm-test-users.conf" <<'EOF'
# Test users of scripts/systemd-vm.sh (not part of dualv).
u operator  1500 "dualv VM test, member of dualv"     /nonexistent /usr/sbin/nologin
u outsider  1501 "dualv VM test, not in group dualv"  /nonexistent /usr/sbin/nologin
EOF
    chroot "$root" /bin/systemd-sysusers >/dev/null || die "systemd-sysusers in the image failed"
    # Smaller image, faster unpacking at every boot: nothing at run time needs Perl's
    # modules (only dpkg and debconf scripts do, and the image never installs a
    # package), the docs, the shell completions or the charset converters.
    rm -rf -- "$root"/usr/share/{doc,man,info,locale,lintian,zsh,bash-completion,common-licenses,perl,perl5} \
        "$root"/usr/lib/x86_64-linux-gnu/{perl,perl5,perl-base,gconv} "$root"/usr/lib/x86_64-linux-gnu/libperl.so* \
        "$root"/var/cache/debconf/*-old "$root"/var/lib/dpkg/*-old "$root"/var/log/*.log "$root"/var/log/apt
}

ROOTFS=
ensure_rootfs() {
    local rel key dir stage
    rel=$(cat "$KDIR/release")
    # The cache key: everything the image is made from.
    key=$({
        printf 'recipe %s\nsuite %s\nmirror %s\nsecurity %s\npackages %s\nmasked %s\nkernel %s\n' \
            "$ROOTFS_RECIPE" "$SUITE" "$MIRROR" "$SECURITY_MIRROR" "${ROOTFS_PACKAGES[*]}" "${MASKED_UNITS[*]}" "$rel"
        declare -f customize_rootfs build_rootfs
        sha256sum "$KDIR"/modules/*.ko | cut -d' ' -f1
    } | sha256sum | cut -c1-16)
    dir=$CACHE/systemd-rootfs/$key
    ROOTFS=$dir/rootfs.cpio
    if ((!REBUILD)) && [[ -f $dir/.ready ]]; then
        log "root filesystem: cached $ROOTFS ($(du -h "$ROOTFS" | cut -f1))"
        return 0
    fi
    stage=$dir.tmp.$$
    STAGE=$stage
    rm -rf -- "$stage"; mkdir -p "$stage"
    local t0=$SECONDS
    build_rootfs "$stage" "$rel"
    touch "$stage/.ready"
    rm -rf -- "$dir"; mv -- "$stage" "$dir"
    STAGE=
    log "root filesystem built in $((SECONDS - t0)) s: $ROOTFS ($(du -h "$ROOTFS" | cut -f1)), key $key"
    # Keep only this image (each one is about 100 MB).
    local old
    for old in "$CACHE"/systemd-rootfs/*; do
        [[ $old == "$dir" || ! -d $old ]] || { log "removing the outdated image ${old##*/}"; rm -rf -- "$old"; }
    done
}

build_rootfs() { # $1 output dir, $2 kernel release
    local out=$1 rel=$2 tree=$WORK/rootfs
    log "building the root filesystem: mmdebstrap --variant=essential $SUITE + ${ROOTFS_PACKAGES[*]} (about 30 s)"
    rm -rf -- "$tree"
    local -a excl=()
    local p
    for p in /usr/share/man/ /usr/share/doc/ /usr/share/locale/ /usr/share/info/; do excl+=(--dpkgopt="path-exclude=$p*"); done
    local inc
    inc=$(IFS=,; echo "${ROOTFS_PACKAGES[*]}")
    if ! mmdebstrap --quiet --mode=root --variant=essential --include="$inc" "${excl[@]}" \
        "$SUITE" "$tree" \
        "deb $MIRROR $SUITE main" "deb $MIRROR $SUITE-updates main" "deb $SECURITY_MIRROR $SUITE-security main" \
        >"$WORK/mmdebstrap.log" 2>&1; then
        tail -n 40 "$WORK/mmdebstrap.log" >&2
        die "mmdebstrap failed (log above); the mirrors were $MIRROR and $SECURITY_MIRROR"
    fi
    [[ -x $tree/lib/systemd/systemd ]] || die "the image has no /lib/systemd/systemd"
    customize_rootfs "$tree" "$rel"
    chroot "$tree" dpkg-query -W -f '${Package} ${Version}\n' >"$out/packages.txt" 2>/dev/null || true
    pack_initrd "$tree" "$out/rootfs.cpio"
    rm -rf -- "$tree"
}

# Everything the VM needs, under the cache lock shared with vcan-tests.sh.
prepare_vm() {
    ((EUID == 0)) || die "needs root (mmdebstrap --mode=root, chroot, apt-get)"
    mkdir -p "$CACHE/kernel" || die "cannot create the cache folder $CACHE"
    exec 9>"$CACHE/.lock"
    flock 9
    ensure_tools mmdebstrap:mmdebstrap chroot:coreutils sha256sum:coreutils
    ensure_kernel
    ensure_vmlinux
    choose_accel
    ensure_rootfs
    exec 9>&-
}

# ------------------------------------------------------------------ one run
# The per-run files go into a second, small cpio appended to the cached one: the
# kernel unpacks both into the same tmpfs, later files winning.
make_payload() { # $1 token, $2 output cpio
    local token=$1 root=$WORK/payload p=$WORK/payload$GUEST_PAYLOAD w e name
    mkdir -p "$p"/{bin,tests,repo} "$root/etc/systemd/system/multi-user.target.wants" \
        "$root/etc/systemd/system/emergency.service.d" "$root/etc/systemd/system/rescue.service.d"
    for w in "${WITH[@]}"; do
        is_static "$w" || warn "${w##*/} is dynamically linked: it runs only if the guest's Debian $SUITE has its libraries (build with --target $MUSL_TARGET)"
        cp -- "$w" "$p/bin/${w##*/}"; chmod 755 "$p/bin/${w##*/}"
    done
    cp -r -- "$REPO/systemd" "$p/repo/systemd"
    mkdir -p "$p/repo/config"
    cp -- "$REPO"/config/*.toml "$p/repo/config/"
    name=${TEST##*/}
    cp -- "$TEST" "$p/tests/$name"; chmod 755 "$p/tests/$name"
    : >"$p/env"
    for e in "${ENVS[@]}"; do printf '%s=%q\n' "${e%%=*}" "${e#*=}" >>"$p/env"; done

    # The guest side of the run: a unit ordered after multi-user.target, so it starts
    # once the boot transaction is done.
    cat >"$root/etc/systemd/system/dualv-vm-run.service" <<EOF
[Unit]
Description=dualv VM test run (scripts/systemd-vm.sh)
After=multi-user.target

[Service]
Type=exec
ExecStart=$GUEST_PAYLOAD/run.sh
StandardInput=null
StandardOutput=tty
StandardError=inherit
TTYPath=/dev/console
TTYReset=no
TTYVHangup=no
EOF
    ln -s ../dualv-vm-run.service "$root/etc/systemd/system/multi-user.target.wants/dualv-vm-run.service"
    # If the boot drops into emergency or rescue mode, say so and end the VM at once
    # instead of waiting for the host's timeout.
    local unit
    for unit in emergency rescue; do
        cat >"$root/etc/systemd/system/$unit.service.d/dualv-vm.conf" <<EOF
[Service]
ExecStartPre=
ExecStart=
ExecStart=$GUEST_PAYLOAD/boot-failed.sh $unit
StandardInput=null
StandardOutput=tty
StandardError=inherit
TTYPath=/dev/console
EOF
    done

    cat >"$p/report.sh" <<'EOF'
# Sourced: report BYTE writes it to qemu's isa-debug-exit (qemu exits with
# (BYTE << 1) | 1); if qemu is still there a second later, power off at once.
report() {
    printf "\\$(printf %03o "$1")" | dd of=/dev/port bs=1 seek=244 count=1 2>/dev/null
    sleep 1
    echo "DUALV-VM: isa-debug-exit did not stop qemu; powering off"
    systemctl poweroff --force --force
}
EOF
    cat >"$p/boot-failed.sh" <<EOF
#!/bin/bash
# systemd entered \$1 mode: print what failed, report "setup failed" (127).
. $GUEST_PAYLOAD/report.sh
echo "DUALV-VM-SETUP-FAILED: systemd entered \$1 mode during boot"
systemctl --failed --no-pager 2>&1
journalctl -b -p warning --no-pager 2>&1 | tail -n 40
echo "DUALV-VM-RESULT $token fail setup"
report 127
EOF
    local guest_timeout=$((TIMEOUT - 20))
    cat >"$p/run.sh" <<EOF
#!/bin/bash
# Generated by scripts/systemd-vm.sh: runs the test script once the boot is done.
. $GUEST_PAYLOAD/report.sh
TOKEN=$token
export PATH=$GUEST_PAYLOAD/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
export HOME=/root TERM=dumb SYSTEMD_COLORS=0 SYSTEMD_PAGER= LC_ALL=C.UTF-8
export DUALV_VM=1 DUALV_VM_PAYLOAD=$GUEST_PAYLOAD DUALV_VM_REPO=$GUEST_PAYLOAD/repo
set -a; . $GUEST_PAYLOAD/env; set +a
state=\$(timeout 60 systemctl is-system-running --wait 2>&1)
echo "DUALV-VM-READY systemd \$(systemctl --version | sed -n '1s/^systemd \\([0-9]*\\).*/\\1/p') as PID 1 (\$(cat /proc/1/comm)), kernel \$(uname -r), \$(nproc) CPU(s), system \$state after \$(cut -d' ' -f1 /proc/uptime) s of uptime"
systemd-analyze time 2>&1 | sed -n '1s/^/DUALV-VM: /p'
if [ "\$state" != running ]; then
    echo "DUALV-VM: warning: the system is '\$state', not 'running':"
    systemctl --failed --no-pager 2>&1
fi
cd /root
timeout -k 5 $guest_timeout $GUEST_PAYLOAD/tests/$name </dev/null 2>&1
rc=\$?
if [ "\$rc" -eq 0 ]; then
    echo "DUALV-VM-RESULT \$TOKEN pass"
    report 0
elif [ "\$rc" -eq 124 ] || [ "\$rc" -eq 137 ]; then
    echo "DUALV-VM: the test script ran out of time (${guest_timeout} s); the last of the journal:"
    journalctl -b --no-pager 2>&1 | tail -n 60
    echo "DUALV-VM-RESULT \$TOKEN fail timeout"
    report 125
else
    echo "DUALV-VM-RESULT \$TOKEN fail \$rc"
    [ "\$rc" -gt 124 ] && rc=124
    report "\$rc"
fi
EOF
    chmod 755 "$p/run.sh" "$p/boot-failed.sh"
    pack_initrd "$root" "$2"
}

RESULT=2
run_vm() {
    local token console=$WORK/console.log rc
    token=$(od -An -N6 -tx1 /dev/urandom | tr -d ' \n')
    make_payload "$token" "$WORK/payload.cpio"
    cat -- "$ROOTFS" "$WORK/payload.cpio" >"$WORK/initrd.cpio"
    # rdinit: the kernel starts systemd straight from the initramfs, which becomes the
    # root file system (there is no /etc/initrd-release, so systemd does not act as an
    # initrd and never switches root). TERM=dumb and log_color=0 keep ANSI codes out of
    # CI logs.
    QEMU_APPEND_EXTRA="rdinit=/lib/systemd/systemd systemd.log_color=0 TERM=dumb${DUALV_VM_APPEND:+ $DUALV_VM_APPEND}"
    qemu_base "$ACCEL"
    log "initramfs: $(du -h "$WORK/initrd.cpio" | cut -f1) (image + $(du -h "$WORK/payload.cpio" | cut -f1) for this run); booting $(cat "$KDIR/release") with systemd as PID 1 under ${ACCEL^^} (timeout ${TIMEOUT}s)"
    log "---------------------------------------------------------------- guest console"
    run_qemu "$WORK/initrd.cpio" "$TIMEOUT" "$console"
    rc=$QEMU_RC
    log "---------------------------------------------------------------- end of console ($QEMU_SECONDS s)"
    local ready
    ready=$(sed -n 's/^DUALV-VM-READY .* after \([0-9.]*\) s of uptime$/\1/p' "$console" | head -n1)
    [[ -z $ready ]] || log "boot: systemd had finished booting ${ready} s after the kernel started"

    local marker_pass=0 marker_fail=0
    grep -qx "DUALV-VM-RESULT $token pass" "$console" && marker_pass=1
    grep -q "^DUALV-VM-RESULT $token fail" "$console" && marker_fail=1
    if ((rc == 1 && marker_pass)); then
        log "PASS: the test script passed in the VM ($QEMU_SECONDS s)"
        RESULT=0
        return 0
    fi
    if ((rc == 124 || rc == 137)); then
        die "VM timed out after ${TIMEOUT}s (raise --timeout; the console above shows where it stopped)"
    fi
    if ((marker_fail)) && grep -q "^DUALV-VM-RESULT $token fail setup" "$console"; then
        die "the guest did not boot systemd to multi-user.target: $(grep '^DUALV-VM-SETUP-FAILED' "$console" | head -n1)"
    fi
    if ((marker_fail)) && grep -q "^DUALV-VM-RESULT $token fail timeout" "$console"; then
        log "FAIL: the test script did not finish within the guest's time limit (see the journal above)"
        RESULT=1
        return 0
    fi
    if ((marker_fail)) && ((rc > 1 && rc % 2 == 1)); then
        log "FAIL: the test script failed (exit $(((rc - 1) / 2))); failed checks:"
        grep -E '^(DUALV-CHECK )?FAIL' "$console" | sed 's/^/  /' >&2 || true
        RESULT=1
        return 0
    fi
    ((rc != 0)) || die "the guest stopped without reporting a result (kernel panic or systemd died: see the console above)"
    ((rc != 1)) || die "qemu reported success but the console has no pass marker for this run: treating it as a failure"
    die "qemu failed (exit $rc) before the guest reported a result"
}

# ------------------------------------------------------------------- main
prepare_vm
if ((SETUP_ONLY)); then
    log "ready: kernel $(cat "$KDIR/release"), accelerator $ACCEL, image $ROOTFS"
    exit 0
fi
run_vm
exit "$RESULT"
