"""`dualvd run --drive can` (our master) against four CiA 402 drives built on
python-canopen (tests/canopen/pydrive.py): bring-up order, zero SDO aborts, operation
enabled, torque and position round trip, and the fault paths (EMCY, a silent node)."""

import math
import time

import common
import od402
import pydrive
from common import say

NM_PER_PERMILLE = od402.RATED_TORQUE_MNM / 1e6   # 0.127 N·m: the drive's torque resolution
NODES = (1, 2, 3, 4)
MASTER_ID = 0x7F
# Python is slow under the VM's emulated CPU (a cycle of four drives took 25-50 ms, one
# TPDO came after 250 ms at load 9): the SYNC->TPDO wait of the python-drive runs there.
SLOW_SYNC_TIMEOUT_US = 1000000
CAN12 = ("a drive without the optional 0x1016/0x6007 must come up (0x1016 written only when "
         "heartbeat_consumer_ms > 0, 0x6007 only with write_abort_connection_option): ")


def drives_for(cfg_path, with_heartbeat_consumer=True):
    cfg = common.load_config(cfg_path)
    return pydrive.DriveSet(common.iface(), cfg, with_heartbeat_consumer)


def describe(e):
    k = e["kind"]
    if k == "sdo":
        return f"sdo-{e['op']} 0x{e['index']:04X}:{e['sub']:02X}" if e["index"] is not None else f"sdo-{e['op']}"
    if k == "write":
        return f"write 0x{e['index']:04X}:{e['sub']:02X}=0x{e['value']:X}" if isinstance(e["value"], int) \
            else f"write 0x{e['index']:04X}:{e['sub']:02X}={e['value']!r}"
    if k == "nmt":
        return f"nmt 0x{e['cmd']:02X}"
    if k == "state":
        return f"state {e['state']}"
    if k == "abort":
        return f"ABORT 0x{e['code']:08X} on 0x{(e['index'] or 0):04X}:{(e['sub'] or 0):02X}"
    return k


def access_summary(events):
    """Compact order of what the master did to one drive: runs of the same kind merged."""
    out = []
    for e in events:
        if e["kind"] in ("cw", "pdo-config", "boot"):
            continue
        d = describe(e)
        if e["kind"] == "sdo" and e["op"] == "download":
            continue   # the matching 'write' says more
        out.append(d)
    return out


def assert_no_aborts(ds, extra=""):
    aborts = ds.log.of(kind="abort")
    assert not aborts, extra + "SDO aborts sent by the python-canopen drives:\n  " + \
        "\n  ".join(f"node {e['node']}: {describe(e)}" for e in aborts)


def assert_bring_up_order(ds, node, heartbeat_consumer=True):
    ev = ds.log.of(node=node)
    kinds = [(i, e) for i, e in enumerate(ev)]
    nmt = [(i, e["cmd"]) for i, e in kinds if e["kind"] == "nmt"]
    # `dualvd run` on CAN brings the drives up once: the encoder check made before any
    # torque reads them torque off (ready to switch on), and the enable continues from
    # there. A second bring-up (NMT stop, SDO configuration again) would leave the bus
    # without SYNC and master heartbeat while it lasts.
    starts = [i for i, c in nmt if c == 0x01]
    assert len(starts) == 1, f"node {node}: {len(starts)} NMT starts, one bring-up expected: {nmt}"
    start = starts[-1]
    first_oe = next((i for i, e in kinds if e["kind"] == "state" and e["state"] == pydrive.OE), None)
    early_stops = [i for i, c in nmt if c == 0x02 and (first_oe is None or i < first_oe)]
    assert not early_stops, f"node {node}: NMT stop before operation enabled (a second bring-up?): {nmt}"
    preops = [i for i, c in nmt if c == 0x80 and i < start]
    assert preops, f"node {node}: no NMT enter pre-operational before NMT start {start}"
    preop = preops[-1]
    def state_at(i):   # the last NMT command before event i (None before any)
        before = [c for j, c in nmt if j < i]
        return before[-1] if before else None
    sdo = [(i, e) for i, e in kinds if e["kind"] == "sdo"]
    # Before pre-operational only reads (the 0x1000 probe of a node whose boot-up the master
    # missed, 0x1018 and the 0x1008-0x100A strings).
    early = [describe(e) for i, e in sdo if state_at(i) is None and not e["op"].startswith("upload")]
    assert not early, f"node {node}: SDO other than uploads before NMT pre-operational: {early}"
    late = [describe(e) for i, e in sdo if state_at(i) == 0x01]
    assert not late, f"node {node}: SDO while operational (the cycle must be PDO only): {late}"
    writes_all = [(i, e["index"], e["sub"], e["value"]) for i, e in kinds if e["kind"] == "write"]
    assert writes_all and all(state_at(i) == 0x80 for i, *_ in writes_all), \
        f"node {node}: SDO writes outside pre-operational"
    writes = [w for w in writes_all if preop < w[0] < start]
    # CiA 301 PDO mapping order for the used PDOs (RPDO1, TPDO1): invalidate the COB-ID,
    # count 0, entries, count n, re-validate the COB-ID last.
    for com, mp in ((0x1400, 0x1600), (0x1800, 0x1A00)):
        seq = [(x, s, v) for _, x, s, v in writes if x in (com, mp)]
        assert seq, f"node {node}: 0x{com:04X}/0x{mp:04X} never written"
        assert seq[0][:2] == (com, 1) and seq[0][2] & 0x80000000, f"node {node}: 0x{com:04X} not invalidated first: {seq}"
        zero = seq.index((mp, 0, 0))
        entries = [k for k, (x, s, v) in enumerate(seq) if x == mp and s >= 1]
        count = max(k for k, (x, s, v) in enumerate(seq) if x == mp and s == 0)
        assert entries and zero < min(entries) and max(entries) < count and seq[count][2] == len(entries), \
            f"node {node}: mapping 0x{mp:04X} out of CiA 301 order: {seq}"
        assert seq[-1][:2] == (com, 1) and not seq[-1][2] & 0x80000000, f"node {node}: 0x{com:04X} not re-enabled last: {seq}"
    w = {(x, s): v for _, x, s, v in writes}
    assert w.get((0x6060, 0)) == 10, f"node {node}: 0x6060 = 10 (CST) not written: {w.get((0x6060, 0))}"
    assert w.get((0x1017, 0)) == 100, f"node {node}: 0x1017 heartbeat producer: {w.get((0x1017, 0))}"
    if heartbeat_consumer:
        hb = w.get((0x1016, 1))
        assert hb is not None and hb >> 16 == MASTER_ID and hb & 0xFFFF > 0, \
            f"node {node}: 0x1016:01 heartbeat consumer of node 0x7F: {hb}"
        assert (0x6007, 0) in w, f"node {node}: 0x6007 abort connection option not written"
    else:
        touched = sorted({(e["index"], e["sub"]) for e in ev if e["kind"] == "sdo" and e["index"] in (0x1016, 0x6007)})
        assert not touched, f"node {node}: the drive has no 0x1016/0x6007 but the master accessed {touched}"
    tp2 = [v for _, x, s, v in writes if (x, s) == (0x1801, 1)]
    assert tp2 and tp2[-1] & 0x80000000, f"node {node}: TPDO2 left valid (configured but disabled): {tp2}"
    # Enable sequence after NMT start: ready to switch on, switched on, operation enabled.
    states = [(i, e["state"]) for i, e in kinds if e["kind"] == "state" and i > start]
    names = [s for _, s in states]
    try:
        a, b, c = (names.index(pydrive.RTSO), names.index(pydrive.SO), names.index(pydrive.OE))
    except ValueError:
        raise AssertionError(f"node {node}: enable sequence incomplete after NMT start: {names}")
    assert a < b < c, f"node {node}: enable sequence out of order: {names}"
    return ev


def wait_all(ds, pred, timeout, what):
    t0 = time.monotonic()
    while not all(pred(d) for d in ds.drives.values()):
        assert time.monotonic() - t0 < timeout, f"{what}: not within {timeout} s; " + \
            ", ".join(f"node {n}: {d.state}, {d.syncs} SYNCs" for n, d in ds.drives.items())
        time.sleep(0.02)


def torque_round_trip(drive, tau_nm):
    """Commanded torque (telemetry, N·m) against the target torque the drive actuated (per
    mille): aligned at the first non-zero command, equal within one step of 0.127 N·m."""
    got = [t for _, cw, t in drive.received]
    want = [round(t / NM_PER_PERMILLE) for t in tau_nm]
    g0 = next((i for i, t in enumerate(got) if t), None)
    w0 = next((i for i, t in enumerate(want) if t), None)
    assert g0 is not None and w0 is not None, f"node {drive.id}: no non-zero torque (drive {g0}, telemetry {w0})"
    best = None
    for shift in range(-3, 4):
        pairs = [(want[i], got[i - w0 + g0 + shift]) for i in range(w0, len(want))
                 if 0 <= i - w0 + g0 + shift < len(got)]
        ok = sum(abs(a - b) <= 1 for a, b in pairs)
        if pairs and (best is None or ok / len(pairs) > best[0]):
            best = (ok / len(pairs), shift, len(pairs), max(abs(a) for a, _ in pairs))
    return best


def check_run(ds, folder, output):
    h, rows = common.telemetry(folder)
    results = []
    for axis, node in enumerate(NODES, start=1):
        d = ds.drives[node]
        ratio, shift, n, peak = torque_round_trip(d, common.column(h, rows, f"tau{axis}_nm"))
        assert ratio >= 0.99 and n > 100 and peak >= 2, \
            f"node {node}: torque round trip {ratio:.3f} of {n} cycles (shift {shift}, peak {peak} per mille)"
        sent = {p for _, p in d.sent_positions}
        q = common.column(h, rows, f"q{axis}_rad")
        matched = sum(round(v * (1 << 20) / (2 * math.pi)) in sent for v in q)
        assert matched >= 0.99 * len(q), f"node {node}: {matched} of {len(q)} telemetry q{axis} values are positions the drive sent"
        moved = max(p for p in sent) - min(p for p in sent)
        assert moved > 0, f"node {node}: the load never moved"
        results.append(f"axis {axis}: torque {ratio * 100:.1f} % of {n} cycles within 1 per mille "
                       f"(peak {peak * NM_PER_PERMILLE:.2f} N·m), position {matched}/{len(q)}, moved {moved} increments")
    assert "tpdo_missed [0, 0, 0, 0]" in output, f"missed TPDOs: {output}"
    for name in h:
        if "consist" in name or name.startswith("e1") or name.startswith("err"):
            v = [abs(x) for x in common.column(h, rows, name)]
            results.append(f"telemetry {name}: max |value| {max(v):.4g}")
    return results


def test_dualvd_brings_up_python_canopen_drives(tmp):
    cfg = common.config(tmp, sync_timeout_us=SLOW_SYNC_TIMEOUT_US)
    ds = drives_for(cfg)
    try:
        rc, out = common.finish(common.run_daemon(cfg, tmp / "run", "0.5"), 600)
    finally:
        ds.close()
    say("  " + ds.timing())
    assert rc == 0, f"dualvd run exit {rc}:\n{out}"
    assert_no_aborts(ds)
    for node in NODES:
        assert_bring_up_order(ds, node)
        assert any(e["state"] == pydrive.OE for e in ds.log.of(node=node, kind="state")), f"node {node}: never enabled"
    say("  node 1, what the master did, in order: " + ", ".join(access_summary(ds.log.of(node=1))))
    for line in check_run(ds, tmp / "run", out):
        say("  " + line)
    # The controlled stop at the end: zero torque and a disable controlword, NMT stop.
    for node, d in ds.drives.items():
        assert d.received and d.received[-1][2] == 0, f"node {node}: last target torque {d.received[-1:]}"
        assert any(e["cmd"] == 0x02 for e in ds.log.of(node=node, kind="nmt")), f"node {node}: no NMT stop at the end"


def test_dualvd_brings_up_drives_without_0x1016_and_0x6007(tmp):
    """A drive without the optional heartbeat consumer (0x1016) and abort connection option
    (0x6007), with heartbeat_consumer_ms = 0 and write_abort_connection_option = false: the
    master must not touch either. With the identity check: axis 1 must report the
    python drive's 0x1018 vendor id and its 0x1008 name (a segmented upload from
    python-canopen's SDO server)."""
    extra = (f"[[can.expected_identity]]\naxis = 1\nvendor_id = 0x{od402.VENDOR_ID:08X}\n"
             f"product_code = 0x{od402.PRODUCT_CODE:08X}\ndevice_name = \"{od402.DEVICE_NAME}\"\n")
    cfg = common.config(tmp, heartbeat_consumer_ms=0, sync_timeout_us=SLOW_SYNC_TIMEOUT_US, extra_can=extra,
                        replace=[("write_abort_connection_option = true ", "write_abort_connection_option = false ")])
    ds = drives_for(cfg, with_heartbeat_consumer=False)
    try:
        rc, out = common.finish(common.run_daemon(cfg, tmp / "run", "0.5"), 600)
    finally:
        ds.close()
    say("  " + ds.timing())
    aborts = ds.log.of(kind="abort")
    assert rc == 0 and not aborts, CAN12 + f"dualvd run exit {rc}, aborts " + \
        ", ".join(f"node {e['node']}: {describe(e)}" for e in aborts) + f"\n{out[-1500:]}"
    for node in NODES:
        assert_bring_up_order(ds, node, heartbeat_consumer=False)
        reads = {(e["index"], e["sub"]) for e in ds.log.of(node=node, kind="sdo") if e["op"] == "upload"}
        assert (0x1018, 1) in reads, f"node {node}: the master never read 0x1018:01 (vendor id): {sorted(reads)}"
    segs = [e for e in ds.log.of(node=1, kind="sdo") if e["op"] == "upload-segment" and e["index"] == 0x1008]
    assert segs, "node 1: 0x1008 was not read by segmented upload"
    say("  node 1, what the master did, in order: " + ", ".join(access_summary(ds.log.of(node=1))))
    for line in check_run(ds, tmp / "run", out):
        say("  " + line)


def fault_run(tmp, inject, what):
    cfg = common.config(tmp, sync_timeout_us=SLOW_SYNC_TIMEOUT_US)
    ds = drives_for(cfg)
    try:
        p = common.run_daemon(cfg, tmp / "run", "60")
        wait_all(ds, lambda d: d.state == pydrive.OE and d.syncs > 50, 300 if common.emulated_cpu() else 30,
                 "operation enabled")
        base = {n: d.syncs for n, d in ds.drives.items()}
        wait_all(ds, lambda d: d.syncs > base[d.id] + 200, 300, "200 SYNCs in operation enabled")
        injected_at = {n: len(d.received) for n, d in ds.drives.items()}
        inject(ds)
        say(f"  injected: {what}")
        rc, out = common.finish(p, 300)
    finally:
        ds.close()
    say("  " + ds.timing())
    assert_no_aborts(ds)
    assert rc == 3, f"dualvd run must end with exit 3 (fault), got {rc}:\n{out}"
    return ds, out, injected_at


def assert_zero_torque_after(ds, injected_at, skip=()):
    for node, d in ds.drives.items():
        if node in skip:
            continue
        after = d.received[injected_at[node]:]
        assert after, f"node {node}: no RPDO after the fault"
        assert after[-1][2] == 0, f"node {node}: last target torque {after[-1][2]} per mille, not zero"
        assert after[-1][1] & 0x0F != 0x0F, f"node {node}: still enable operation (0x{after[-1][1]:04X})"


def test_python_drive_emcy_faults_dualvd_with_zero_torque(tmp):
    ds, out, at = fault_run(tmp, lambda ds: ds.drives[2].fault(0x2310), "EMCY 0x2310 from node 2")
    assert "axis 2" in out and "0x2310" in out, f"the fault names axis 2 and code 0x2310:\n{out}"
    assert_zero_torque_after(ds, at, skip=(2,))
    h, rows = common.telemetry(tmp / "run")
    last = rows[-1]
    assert last[h.index("state")] == 7, f"telemetry ends in state {last[h.index('state')]}, not Fault (7)"
    assert all(last[h.index(f"tau{i}_nm")] == 0.0 for i in range(1, 5)), "telemetry: last torques not zero"
    say("  " + next((line for line in out.splitlines() if "0x2310" in line), "").strip())


def test_python_drive_gone_silent_faults_dualvd_naming_the_axis(tmp):
    ds, out, at = fault_run(tmp, lambda ds: ds.drives[3].go_silent(), "node 3 silent (no TPDO, SDO, heartbeat)")
    assert "axis 3" in out and "did not answer" in out, f"the fault names axis 3 as silent:\n{out}"
    assert_zero_torque_after(ds, at, skip=(3,))
    say("  " + next((line for line in out.splitlines() if "did not answer" in line), "").strip())


TESTS = [test_dualvd_brings_up_python_canopen_drives,
         test_python_drive_emcy_faults_dualvd_with_zero_torque,
         test_python_drive_gone_silent_faults_dualvd_naming_the_axis,
         test_dualvd_brings_up_drives_without_0x1016_and_0x6007]
