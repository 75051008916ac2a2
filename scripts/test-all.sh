#!/usr/bin/env bash
# The whole dualv test suite: exactly what CI runs (.ci/run) and what a user runs.
#   1. every unit, physics, configuration, simulation and end-to-end test (cargo test);
#      then the service build (`-p dualvd --no-default-features`, debug) refusing the lab;
#   2. the systemd unit checks (systemd-analyze verify, security score <= 2.0), and the
#      reliability campaign (scripts/reliability-campaign.py: bad command lines, signals
#      at random times, injected faults and a panic, a full disk, two writers, SIGKILL,
#      plus the configuration fuzzer's summary) regenerating docs/reliability.md;
#   3. the vcan integration tests (CAN backend against the CiA 402 emulator), natively
#      where vcan0 can be created, otherwise inside a throw-away qemu VM
#      (scripts/vcan-tests.sh installs and downloads what it needs). Never skipped:
#      if neither way works this script fails and says why;
#   3b. interoperability with third-party code: telemetry.mcap read by the MCAP project's
#      Python reader and validated with jsonschema, the live Foxglove WebSocket stream
#      subscribed to by a client written from the protocol's spec (scripts/interop-tests.sh;
#      scripts/interop-venv.sh installs the pinned PyPI packages);
#   3c. python-canopen drives under `dualvd run --drive can` and a python-canopen master
#      driving `dualvd emulate`, over vcan (scripts/canopen-interop.sh, in the VM here);
#   4. systemd/dualvd.service under a real systemd as PID 1, inside a throw-away qemu VM
#      (scripts/systemd-vm.sh builds and caches a minimal Debian image; needs root):
#      install, READY while idle, ctl for group dualv only, an experiment on the mock,
#      watchdog restart back to idle, controlled stop, journal, security score, state
#      directory permissions (tests/systemd-vm/check-unit.sh). Never
#      skipped either: if the VM cannot be built or booted, this script fails.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

# Each stage's time goes into the log (CI's limit is 90 min; the goal is <= 30 min on an
# idle 2-core machine from a cold cache).
started=$SECONDS
stage_started=$SECONDS
stage_name=
step() {
    if [ -n "$stage_name" ]; then
        printf '==== [%4d s] done in %d s: %s\n' $((SECONDS - started)) $((SECONDS - stage_started)) "$stage_name"
    fi
    stage_name=$*
    stage_started=$SECONDS
    printf '\n==== [%4d s] %s\n' $((SECONDS - started)) "$*"
}

# A cold run writes about 6 GiB (the debug build, the one musl release build, the VM images); a disk
# that fills half-way fails a late stage with a confusing message, so say it up front.
for dir in "$PWD" "${TMPDIR:-/tmp}"; do
    free_mib=$(df -Pk -- "$dir" 2>/dev/null | awk 'NR == 2 { printf "%d", $4 / 1024 }') || free_mib=
    echo "test-all: ${free_mib:-?} MiB free in $dir"
    if [ -n "$free_mib" ] && [ "$free_mib" -lt 8192 ]; then
        echo "test-all: warning: under 8 GiB free in $dir; a cold run needs about 6 GiB (builds and VM images)" >&2
    fi
done

step "cargo test --workspace (unit, physics, config, simulation, real-time end-to-end)"
# The configuration fuzzer (config/tests/fuzz_mutations.rs) leaves its summary here for
# the reliability campaign below.
campaign_tmp=$(mktemp -d "${TMPDIR:-/tmp}/dualv-campaign.XXXXXX")
trap 'rm -rf -- "$campaign_tmp"' EXIT
DUALV_CAMPAIGN_OUT="$campaign_tmp/config-fuzz.json" cargo test --workspace --locked --no-fail-fast

step "the service build (no lab, no emulator, no fault hooks) builds, and refuses the lab's commands"
# Debug profile: it reuses the test build's dependencies, so it adds no release build.
cargo build --locked -p dualvd --no-default-features
service_bin="$PWD/target/debug/dualvd"
service_out=$(mktemp -d "${TMPDIR:-/tmp}/dualv-service-build.XXXXXX")
set +e
"$service_bin" simulate --duration 1 --out "$service_out/sim" 2>"$service_out/stderr"
service_rc=$?
set -e
if [ "$service_rc" -ne 2 ] || ! grep -q "built without the lab (cargo feature \`lab\`)" "$service_out/stderr"; then
    echo "test-all: the service build's simulate exited $service_rc, expected 2 naming the feature:" >&2
    cat "$service_out/stderr" >&2
    exit 1
fi
rm -rf -- "$service_out"
# target/debug/dualvd is now the service build; every later stage runs the musl binary.

step "one release build: the static (musl) dualvd every later stage runs, natively and in the VMs"
# One release build serves every stage: a static (musl) binary runs natively as well as
# inside the VMs' initramfs, so there is no second (glibc) release build.
musl=x86_64-unknown-linux-musl
rustup target list --installed | grep -qx "$musl" || rustup target add "$musl"
# The MCAP writer's zstd-sys is C: the musl build needs a musl C compiler. Debian's
# musl-tools has `musl-gcc`, which cc-rs does not look for by itself.
if ! command -v x86_64-linux-musl-gcc >/dev/null && ! command -v musl-gcc >/dev/null; then
    if [ "$(id -u)" -eq 0 ] && command -v apt-get >/dev/null; then
        apt-get install -y musl-tools >/dev/null 2>&1 \
            || { apt-get update >/dev/null && apt-get install -y musl-tools >/dev/null; }
    else
        echo "test-all: the musl build needs a musl C compiler (Debian: apt-get install musl-tools)" >&2
        exit 1
    fi
fi
command -v x86_64-linux-musl-gcc >/dev/null || export CC_x86_64_unknown_linux_musl=musl-gcc
cargo build --release --locked --target "$musl" -p dualvd
bin="$PWD/target/$musl/release/dualvd"

step "systemd unit checks"
DUALVD_BIN="$bin" scripts/check-systemd.sh

step "reliability campaign (signals, faults, full disk, concurrent runs, bad input) -> docs/reliability.md"
python3 scripts/reliability-campaign.py --bin "$bin" \
    --config-fuzz-json "$campaign_tmp/config-fuzz.json"

step "interoperability: telemetry.mcap read by the mcap package, the live stream by a Foxglove WebSocket client written from the spec"
scripts/interop-tests.sh --bin "$bin"

step "vcan integration tests (CAN backend against the CiA 402 emulator)"
vcan_exe=$(cargo test --release --locked --target "$musl" -p dualv-tests --test vcan --no-run 2>&1 \
    | sed -n 's/.*Executable .*(\(.*\))$/\1/p' | tail -n 1)
[ -x "$vcan_exe" ] || { echo "test-all: could not build the vcan test executable" >&2; exit 1; }
scripts/vcan-tests.sh --auto --with "$bin" --env DUALVD_BIN=/bin/dualvd \
    --args "--ignored --test-threads=1" -- "$PWD/$vcan_exe"

step "CANopen interoperability: python-canopen drives and master against dualvd (vcan; VM if needed)"
scripts/canopen-interop.sh --dualvd "$bin"

step "dualvd.service under systemd as PID 1 (throw-away qemu VM)"
scripts/systemd-vm.sh --with "$bin"
step "all test stages passed"
printf '==== total %d s\n' $((SECONDS - started))
