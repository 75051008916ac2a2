# shellcheck shell=bash disable=SC2034 # the globals set here are read by the sourcing script
# Shared by scripts/vcan-tests.sh and scripts/systemd-vm.sh (sourced, not run): the
# host side of the throw-away qemu VMs. Installs qemu and busybox-static with apt,
# downloads the Debian kernel package once (apt-get download, unpacked only into the
# cache, never into /boot), unpacks its ELF vmlinux for a fast PVH boot, extracts the
# CAN modules, probes KVM, packs initramfs archives and builds the qemu command line.
#
# The sourcing script defines before calling anything here:
#   log MSG / warn MSG / die MSG   (die exits; its status is the caller's choice)
#   CACHE  the cache folder (created here as needed)
#   WORK   a private scratch folder of this run (mode 0711: apt's _apt user enters it)
#   MUSL_TARGET  the Rust target triple of static test builds
# and gets: KDIR (the unpacked kernel: vmlinuz, vmlinux, config, release, modules/),
# BUSYBOX, ACCEL (tcg|kvm), QEMU (an array; append -initrd FILE), plus the helpers below.
# QEMU_APPEND_EXTRA, if set before qemu_base, is appended to the kernel command line.

# Loaded in this order (dependencies first); every one must load.
REQUIRED_MODULES=(drivers/net/can/dev/can-dev drivers/net/can/vcan net/can/can net/can/can-raw)
# Loaded after them if present; a failure is only reported.
OPTIONAL_MODULES=(net/can/can-bcm net/can/can-gw net/can/can-isotp drivers/net/can/vxcan)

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
# Host tools every VM needs (qemu, a static busybox), plus extra "COMMAND:PACKAGE" pairs:
# each PACKAGE is installed when its COMMAND is missing.
ensure_tools() {
    local missing=() pair
    command -v qemu-system-x86_64 >/dev/null || missing+=(qemu-system-x86)
    BUSYBOX=/bin/busybox
    [[ -x $BUSYBOX ]] && is_static "$BUSYBOX" || missing+=(busybox-static)
    for pair in "$@"; do
        command -v "${pair%%:*}" >/dev/null || missing+=("${pair#*:}")
    done
    for t in timeout sed flock dpkg-deb tar od; do command -v "$t" >/dev/null || die "'$t' not found on this host"; done
    if ((${#missing[@]})); then apt_install "${missing[@]}"; fi
    command -v qemu-system-x86_64 >/dev/null || die "qemu-system-x86_64 still missing after installing qemu-system-x86"
    is_static "$BUSYBOX" || die "$BUSYBOX is not statically linked even after installing busybox-static"
    for pair in "$@"; do
        command -v "${pair%%:*}" >/dev/null || die "${pair%%:*} still missing after installing ${pair#*:}"
    done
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
# A full disk is the usual cause of a failed pack: the room is checked first (the
# archive is about the size of the tree), and a failure still carries cpio's own words
# and the free space, so the cause is named, not guessed.
pack_initrd() { # $1 root dir, $2 output file
    local err=$WORK/cpio.err out_dir size_kb
    out_dir=$(dirname -- "$2")
    # Apparent size: the archive holds the bytes, not the blocks a small file occupies.
    size_kb=$(du -sk --apparent-size -- "$1" 2>/dev/null | cut -f1) || size_kb=
    require_free_space "$out_dir" $(((${size_kb:-0} + 1023) / 1024 + 64)) "the initramfs of ${size_kb:-?} KiB"
    if ! (cd "$1" && find . -mindepth 1 | LC_ALL=C sort | "$BUSYBOX" cpio -o -H newc 2>"$err") >"$2"; then
        [[ ! -s $err ]] || tail -n 5 -- "$err" >&2
        die "packing the initramfs $2 failed: the tree $1 holds ${size_kb:-?} KiB, $(free_mib "$out_dir") MiB are free in $out_dir"
    fi
}

free_mib() { # $1 folder: MiB free there, or ? if df cannot tell (never fails: set -e)
    local out
    out=$(df -Pk -- "$1" 2>/dev/null | awk 'NR == 2 { printf "%d", $4 / 1024 }') || out=
    echo "${out:-?}"
}

# Refuse early, with the numbers, when a folder lacks the room a step needs.
require_free_space() { # $1 folder, $2 MiB needed, $3 what for
    local free
    free=$(free_mib "$1")
    [[ $free != "?" ]] || return 0
    if ((free < $2)); then
        die "only $free MiB free in $1, $3 needs about $2 MiB (free some space, or point TMPDIR / DUALV_VM_CACHE at a disk with room)"
    fi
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
        -kernel "$KERNEL_IMAGE" -append "console=ttyS0 quiet panic=-1${QEMU_APPEND_EXTRA:+ $QEMU_APPEND_EXTRA}")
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


# Boots "${QEMU[@]}" with the initramfs $1 under a wall-clock limit of $2 seconds,
# streams the guest console (CR stripped) to stdout and into the file $3, and sets
# QEMU_RC (124 or 137: timed out; (byte << 1) | 1: the guest wrote byte to isa-debug-exit)
# and QEMU_SECONDS (wall time of the boot).
QEMU_RC=
QEMU_SECONDS=
run_qemu() { # $1 initrd, $2 timeout in s, $3 console log file
    local t0=$SECONDS
    set +e
    timeout -k 10 "$2" "${QEMU[@]}" -initrd "$1" </dev/null | sed -u 's/\r$//' | tee "$3"
    QEMU_RC=${PIPESTATUS[0]}
    set -e
    QEMU_SECONDS=$((SECONDS - t0))
}
