#!/usr/bin/env bash
# The CANopen interoperability tests (issue 12, item 6): a third-party CANopen stack,
# python-canopen (on python-can's SocketCAN interface), against dualvd over vcan:
#   - CiA 402 drives built on python-canopen's LocalNode (its SDO server, PDO maps, NMT
#     slave) on a load model, driven by `dualvd run --drive can`;
#   - a python-canopen master (Network, RemoteNode, SDO client, PDO configuration, NMT,
#     SYNC) driving `dualvd emulate`.
# The tests are tests/canopen/*.py; what they assert is in docs/can-interop.md.
#
# Where: natively if vcan0 can be made (then in a venv, <repo>/.venv-canopen), otherwise
# in the qemu VM of scripts/vcan-tests.sh, with a Debian root filesystem holding Python 3
# and the pinned wheels below under /py (built once with mmdebstrap and cached in
# <repo>/.vm-cache/canopen-rootfs; needs root). Never skipped: if that environment cannot
# be built, this script fails and says why.
#
# Usage: scripts/canopen-interop.sh [--auto|--native|--vm] [--dualvd FILE] [TEST...]
#   --dualvd FILE  a static (musl) dualvd to test; default: build it
#                  (cargo build --release --locked --target x86_64-unknown-linux-musl -p dualvd)
#   TEST...        only these tests (names as printed by tests/canopen/run.py --list)
# Exit status: 0 all passed, 1 a test failed, 2 the environment could not be set up.
set -euo pipefail

SCRIPT_DIR=$(cd -- "$(dirname -- "${BASH_SOURCE[0]}")" && pwd -P)
REPO=$(cd -- "$SCRIPT_DIR/.." && pwd -P)
CACHE=${DUALV_VM_CACHE:-$REPO/.vm-cache}
MUSL_TARGET=x86_64-unknown-linux-musl

# The third-party stack, pinned: python-canopen and python-can with their dependencies
# (installed with --no-deps, so this list is the whole set), all from PyPI.
PY_WHEELS=(canopen==2.4.1 python-can==4.6.1 wrapt==1.17.3 packaging==25.0 typing_extensions==4.15.0)
# The guest's Python: Debian's python3 (3.11.2 in bookworm) on mmdebstrap's essential set.
SUITE=${DUALV_VM_SUITE:-bookworm}
MIRROR=${DUALV_VM_MIRROR:-http://deb.debian.org/debian}
SECURITY_MIRROR=${DUALV_VM_SECURITY_MIRROR:-http://deb.debian.org/debian-security}
ROOTFS_PACKAGES=(python3-minimal libpython3.11-stdlib)
ROOTFS_RECIPE=1

log() { printf 'canopen-interop: %s\n' "$*" >&2; }
warn() { printf 'canopen-interop: warning: %s\n' "$*" >&2; }
die() { printf 'canopen-interop: error: %s\n' "$*" >&2; exit 2; }
# shellcheck source=scripts/vm-common.sh
. "$SCRIPT_DIR/vm-common.sh"

MODE=auto
DUALVD=
TESTS=()
while (($#)); do
    case $1 in
        --auto | --native | --vm) MODE=${1#--}; shift ;;
        --dualvd) (($# >= 2)) || { echo "--dualvd needs a FILE" >&2; exit 64; }; DUALVD=$2; shift 2 ;;
        -h | --help) sed -n '2,20p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        -*) echo "canopen-interop: unknown option $1 (see --help)" >&2; exit 64 ;;
        *) TESTS+=("$1"); shift ;;
    esac
done

WORK=
STAGE=
cleanup() {
    [[ -z $STAGE ]] || rm -rf -- "$STAGE"
    [[ -z $WORK || ! -d $WORK ]] || rm -rf -- "$WORK"
}
trap cleanup EXIT
WORK=$(mktemp -d "${TMPDIR:-/tmp}/canopen-interop.XXXXXX")
chmod 711 "$WORK"

# ------------------------------------------------------------------ dualvd
if [[ -z $DUALVD ]]; then
    command -v cargo >/dev/null || die "cargo not found: cannot build dualvd (or pass --dualvd FILE)"
    log "cargo build --release --locked --target $MUSL_TARGET -p dualvd"
    (cd "$REPO" && cargo build --release --locked --target "$MUSL_TARGET" -p dualvd >&2) || die "building dualvd failed"
    DUALVD=$REPO/target/$MUSL_TARGET/release/dualvd
fi
[[ $DUALVD == /* ]] || DUALVD=$PWD/$DUALVD
[[ -x $DUALVD ]] || die "dualvd '$DUALVD' is not an executable file"

pick_python() { # the host's Debian python3 (same minor version as the guest's)
    local p
    for p in /usr/bin/python3 python3; do
        if command -v "$p" >/dev/null && "$p" -c 'import sys; assert sys.version_info[:2] == (3, 11)' 2>/dev/null; then
            echo "$p"; return 0
        fi
    done
    command -v python3 || die "no python3 on the host (needed to run pip)"
}

# ------------------------------------------------------------------ native
native_ok() {
    ip link show dev "${DUALV_VCAN_IFACE:-vcan0}" 2>/dev/null | grep -q link/can && return 0
    ((EUID == 0)) || return 1
    modprobe vcan 2>/dev/null || true
    ip link add dev "${DUALV_VCAN_IFACE:-vcan0}" type vcan 2>/dev/null && ip link set up dev "${DUALV_VCAN_IFACE:-vcan0}"
}

if [[ $MODE == native ]] || { [[ $MODE == auto ]] && native_ok; }; then
    native_ok || die "native vcan is not available (no vcan interface, or not root)"
    venv=$REPO/.venv-canopen
    stamp=$venv/.installed
    if [[ ! -x $venv/bin/python || $(cat "$stamp" 2>/dev/null) != "${PY_WHEELS[*]}" ]]; then
        log "creating $venv with ${PY_WHEELS[*]}"
        rm -rf -- "$venv"
        "$(pick_python)" -m venv "$venv" >&2 || die "python3 -m venv failed (install python3-venv)"
        "$venv/bin/pip" install --quiet --disable-pip-version-check --no-deps "${PY_WHEELS[@]}" >&2 ||
            die "pip install ${PY_WHEELS[*]} failed"
        printf '%s' "${PY_WHEELS[*]}" >"$stamp"
    fi
    log "running natively on ${DUALV_VCAN_IFACE:-vcan0}"
    set +e
    DUALV_VCAN_IFACE=${DUALV_VCAN_IFACE:-vcan0} DUALVD_BIN=$DUALVD \
        "$venv/bin/python" -u "$REPO/tests/canopen/run.py" "${TESTS[@]}"
    rc=$?
    set -e
    ((rc == 0)) || exit 1
    exit 0
fi

# ---------------------------------------------------------------------- VM
((EUID == 0)) || die "the VM's Python root filesystem needs root (mmdebstrap --mode=root); native vcan is not available either"
mkdir -p "$CACHE" || die "cannot create the cache folder $CACHE"
ensure_tools mmdebstrap:mmdebstrap sha256sum:coreutils

ROOTFS=
build_rootfs() { # $1 output dir
    local out=$1 top=$WORK/rootfs tree=$WORK/rootfs/py py
    rm -rf -- "$top"; mkdir -p "$top"
    log "building the guest's Python: mmdebstrap --variant=essential $SUITE + ${ROOTFS_PACKAGES[*]}"
    local -a excl=()
    local p inc
    for p in /usr/share/man/ /usr/share/doc/ /usr/share/locale/ /usr/share/info/; do excl+=(--dpkgopt="path-exclude=$p*"); done
    inc=$(IFS=,; echo "${ROOTFS_PACKAGES[*]}")
    if ! mmdebstrap --quiet --mode=root --variant=essential --include="$inc" "${excl[@]}" \
        "$SUITE" "$tree" \
        "deb $MIRROR $SUITE main" "deb $MIRROR $SUITE-updates main" "deb $SECURITY_MIRROR $SUITE-security main" \
        >"$WORK/mmdebstrap.log" 2>&1; then
        tail -n 40 "$WORK/mmdebstrap.log" >&2
        die "mmdebstrap failed (log above); the mirrors were $MIRROR and $SECURITY_MIRROR"
    fi
    [[ -x $tree/usr/bin/python3 ]] || die "the image has no /usr/bin/python3"
    chroot "$tree" dpkg-query -W -f '${Package} ${Version}\n' >"$out/packages.txt" 2>/dev/null || true
    log "pip install --target /py/opt/canopen-py ${PY_WHEELS[*]} (cp311 wheels)"
    py=$(pick_python)
    if ! "$py" -m pip install --quiet --disable-pip-version-check --no-deps --no-compile --only-binary=:all: \
        --python-version 3.11 --implementation cp --abi cp311 --platform manylinux2014_x86_64 \
        --target "$tree/opt/canopen-py" "${PY_WHEELS[@]}" >"$WORK/pip.log" 2>&1; then
        tail -n 30 "$WORK/pip.log" >&2
        die "pip install ${PY_WHEELS[*]} failed (PyPI unreachable?)"
    fi
    printf '%s\n' "${PY_WHEELS[@]}" >>"$out/packages.txt"
    # (sys.path: /opt/canopen-py through a .pth file in the guest's site-packages.)
    mkdir -p "$tree/usr/lib/python3/dist-packages"
    echo /opt/canopen-py >"$tree/usr/lib/python3/dist-packages/dualv-canopen.pth"
    # Compile the wheels with the guest's own interpreter: no .pyc writes at every boot.
    chroot "$tree" /usr/bin/python3 -m compileall -q /opt/canopen-py >/dev/null || die "compileall in the image failed"
    chroot "$tree" /usr/bin/python3 -c 'import canopen, can; print("canopen", canopen.__version__, "python-can", can.__version__)' \
        >"$WORK/versions" 2>&1 </dev/null || { cat "$WORK/versions" >&2; die "python-canopen does not import in the image"; }
    rm -rf -- "$tree"/usr/share/{doc,man,info,locale,lintian,zsh,bash-completion,common-licenses,perl,perl5} \
        "$tree"/usr/lib/x86_64-linux-gnu/{perl,perl5,perl-base,gconv} "$tree"/usr/lib/x86_64-linux-gnu/libperl.so* \
        "$tree"/var/cache/apt "$tree"/var/lib/apt/lists "$tree"/var/log/*
    mkdir -p "$tree"/{proc,sys,dev,tmp,usr/local/bin,opt/dualv-canopen}
    pack_initrd "$top" "$out/rootfs.cpio"
    rm -rf -- "$top"
}

ensure_rootfs() {
    local key dir
    key=$({
        printf 'recipe %s\nsuite %s\nmirror %s\nsecurity %s\npackages %s\nwheels %s\n' \
            "$ROOTFS_RECIPE" "$SUITE" "$MIRROR" "$SECURITY_MIRROR" "${ROOTFS_PACKAGES[*]}" "${PY_WHEELS[*]}"
        declare -f build_rootfs
    } | sha256sum | cut -c1-16)
    dir=$CACHE/canopen-rootfs/$key
    ROOTFS=$dir/rootfs.cpio
    if [[ -f $dir/.ready ]]; then
        log "guest Python: cached $ROOTFS ($(du -h "$ROOTFS" | cut -f1))"
        return 0
    fi
    STAGE=$dir.tmp.$$
    rm -rf -- "$STAGE"; mkdir -p "$STAGE"
    local t0=$SECONDS
    build_rootfs "$STAGE"
    touch "$STAGE/.ready"
    rm -rf -- "$dir"; mv -- "$STAGE" "$dir"
    STAGE=
    log "guest Python built in $((SECONDS - t0)) s: $ROOTFS ($(du -h "$ROOTFS" | cut -f1)), $(cat "$WORK/versions")"
    local old
    for old in "$CACHE"/canopen-rootfs/*; do
        [[ $old == "$dir" || ! -d $old ]] || { log "removing the outdated image ${old##*/}"; rm -rf -- "$old"; }
    done
}

exec 9>"$CACHE/.lock"
flock 9
ensure_rootfs
exec 9>&-

# The run's own files: the tests and dualvd, inside the Python root.
stage=$WORK/stage
mkdir -p "$stage/py/opt/dualv-canopen" "$stage/py/usr/local/bin"
cp -- "$REPO"/tests/canopen/*.py "$stage/py/opt/dualv-canopen/"
cp -- "$REPO/config/dual-v-can.toml" "$stage/py/opt/dualv-canopen/"
cp -- "$DUALVD" "$stage/py/usr/local/bin/dualvd"
is_static "$DUALVD" || warn "$DUALVD is dynamically linked: build it with --target $MUSL_TARGET (the guest has Debian's libc, it may still run)"
args=()
for t in "${TESTS[@]}"; do args+=("$t"); done
exec "$SCRIPT_DIR/vcan-tests.sh" --vm --initrd "$ROOTFS" --tree "$stage" \
    --env DUALVD_BIN=/usr/local/bin/dualvd --timeout "${DUALV_VM_TIMEOUT:-1500}" \
    -- "$REPO/tests/canopen/guest-entry.sh" "${args[@]}"
