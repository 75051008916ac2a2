"""A python-canopen master (Network, RemoteNode, SDO client, PDO configuration, NMT, SYNC,
EMCY consumer) driving `dualvd emulate`: identity and mode by SDO, PDOs configured by
python-canopen's own PdoMap.save(), the CiA 402 enable sequence, torque and position
round trip, an injected EMCY, and what the emulated drives do when the master falls silent."""

import math
import os
import threading
import time

import canopen
from canopen.sdo.exceptions import SdoAbortedError

import common
import od402
import pydrive
from common import say

MASTER_ID = 0x7F
NM_PER_PERMILLE = od402.RATED_TORQUE_MNM / 1e6


class Master:
    def __init__(self, cfg_path, consumer_ms):
        cfg = common.load_config(cfg_path)
        self.ids = cfg["can"]["node_ids"]
        self.consumer_ms = consumer_ms
        self.network = canopen.Network()
        self.network.connect(interface=pydrive.common_bus_type(), channel=common.iface())
        self.nodes = {n: self.network.add_node(canopen.RemoteNode(n, od402.build(n))) for n in self.ids}
        self.cond = threading.Condition()
        self.heard = {n: [] for n in self.ids}      # heartbeat / boot-up states
        self.tpdo = {n: {} for n in self.ids}       # last TPDO values by object index
        self.count = {n: 0 for n in self.ids}       # TPDO1 frames received
        self.aborts = []
        self.heartbeat_task = None
        for n, node in self.nodes.items():
            node.nmt.add_heartbeat_callback(lambda state, n=n: self._heard(n, state))

    def _heard(self, n, state):
        with self.cond:
            self.heard[n].append((time.monotonic(), state))
            self.cond.notify_all()

    def wait_bootup(self, timeout):
        t0 = time.monotonic()
        with self.cond:
            while not all(any(s == 0 for _, s in self.heard[n]) for n in self.ids):
                left = timeout - (time.monotonic() - t0)
                assert left > 0, f"no boot-up message from every node: {self.heard}"
                self.cond.wait(left)

    def sdo(self, n, index, sub=None, value=None):
        """One SDO access through python-canopen's SDO client, aborts recorded and raised."""
        var = self.nodes[n].sdo[index] if sub is None else self.nodes[n].sdo[index][sub]
        try:
            if value is None:
                return var.raw
            var.raw = value
        except SdoAbortedError as e:
            self.aborts.append((n, index, sub, e.code))
            raise

    def configure(self, n):
        node = self.nodes[n]
        # RPDO1: controlword + target torque; TPDO1: statusword + position actual; TPDO2:
        # torque actual + velocity actual; the rest disabled. All on SYNC (type 1).
        layout = {("rpdo", 1): [0x6040, 0x6071], ("tpdo", 1): [0x6041, 0x6064], ("tpdo", 2): [0x6077, 0x606C]}
        for kind, pdos, base in (("rpdo", node.rpdo, 0x200), ("tpdo", node.tpdo, 0x180)):
            for k in range(1, 5):
                m = pdos[k]
                m.cob_id = base + 0x100 * (k - 1) + n
                m.clear()
                objs = layout.get((kind, k))
                m.enabled = bool(objs)
                m.trans_type = 1 if objs else None
                for index in objs or ():
                    m.add_variable(index)
                try:
                    m.save()
                except SdoAbortedError as e:
                    self.aborts.append((n, "pdo", (kind, k), e.code))
                    raise
        node.tpdo[1].add_callback(lambda m, n=n: self._tpdo(n, m, True))
        node.tpdo[2].add_callback(lambda m, n=n: self._tpdo(n, m, False))

    def _tpdo(self, n, m, first):
        values = {v.index: v.raw for v in m.map}
        with self.cond:
            self.tpdo[n].update(values)
            if first:
                self.count[n] += 1
                self.cond.notify_all()

    def start_heartbeat(self):
        self.heartbeat_task = self.network.send_periodic(0x700 + MASTER_ID, [0x05], 0.1)

    def stop_heartbeat(self):
        if self.heartbeat_task:
            self.heartbeat_task.stop()
            self.heartbeat_task = None

    def cycle(self, cw, torque_permille, timeout=5.0):
        """SYNC, wait for every TPDO1, then one RPDO1 per node (actuated at the next SYNC)."""
        with self.cond:
            before = dict(self.count)
        self.network.sync.transmit()
        t0 = time.monotonic()
        with self.cond:
            while not all(self.count[n] > before[n] for n in self.ids):
                left = timeout - (time.monotonic() - t0)
                assert left > 0, f"TPDO1 missing after SYNC: {self.count} (before {before})"
                self.cond.wait(left)
            snap = {n: dict(v) for n, v in self.tpdo.items()}
        for i, n in enumerate(self.ids):
            m = self.nodes[n].rpdo[1]
            m.map[0].raw = cw[i] if isinstance(cw, (list, tuple)) else cw
            m.map[1].raw = torque_permille[i] if isinstance(torque_permille, (list, tuple)) else torque_permille
            m.transmit()
        return snap

    def close(self):
        self.stop_heartbeat()
        self.network.disconnect()


def wait_emcy(node, code, timeout):
    """The first EMCY with this code in python-canopen's EMCY consumer log (EmcyConsumer.wait
    only sees EMCYs that arrive after it is called)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        for e in list(node.emcy.log):
            if e.code == code:
                return e
        time.sleep(0.01)
    return None


def statusword(snap, n):
    return snap[n][0x6041]


def bring_up(tmp, consumer_ms, control=None):
    """Emulator up, python-canopen master through NMT, SDO identity, PDO configuration,
    heartbeats, NMT start and the CiA 402 enable sequence. Returns (master, emulator, log)."""
    cfg = common.config(tmp)
    m = Master(cfg, consumer_ms)
    emu = common.emulator(cfg, control)
    report = []
    try:
        m.wait_bootup(30)
        for n, node in m.nodes.items():
            node.nmt.state = "PRE-OPERATIONAL"
        for n in m.ids:
            dt = m.sdo(n, 0x1000)
            assert dt & 0xFFFF == 402, f"node {n}: 0x1000 device type 0x{dt:08X} is not CiA 402"
            ident = [m.sdo(n, 0x1018, s) for s in range(1, 5)]
            assert m.sdo(n, 0x1018, 0) >= 4, f"node {n}: 0x1018 has fewer than 4 entries"
            modes = m.sdo(n, 0x6502)
            assert modes & (1 << 9), f"node {n}: 0x6502 = 0x{modes:08X} does not support CST (bit 9)"
            rated = m.sdo(n, 0x6076)
            assert rated == od402.RATED_TORQUE_MNM, f"node {n}: 0x6076 rated torque {rated} mN·m"
            try:   # optional strings (segmented upload); the emulator may not have them
                name = m.sdo(n, 0x1008)
            except SdoAbortedError as e:
                m.aborts.pop()
                name = f"absent (abort 0x{e.code:08X})"
            if n == m.ids[0]:
                report.append(f"node {n}: 0x1000 0x{dt:08X}, 0x1018 {[hex(v) for v in ident]}, 0x6502 0x{modes:X}, "
                              f"0x6076 {rated}, 0x1008 {name!r}")
            m.configure(n)
            m.sdo(n, 0x6060, value=10)
            assert m.sdo(n, 0x6061) == 10, f"node {n}: 0x6061 does not show CST after 0x6060 = 10"
            m.sdo(n, 0x1017, value=100)
            m.sdo(n, 0x1016, 1, value=(MASTER_ID << 16) | consumer_ms)
            m.sdo(n, 0x6007, value=1)
        m.start_heartbeat()
        for node in m.nodes.values():
            node.nmt.state = "OPERATIONAL"
        # CiA 402: shutdown until ready to switch on, switch on, enable operation.
        seq = []
        for cw, want in ((0x06, 0x21), (0x07, 0x23), (0x0F, 0x27)):
            for _ in range(20):
                snap = m.cycle(cw, 0)
                if all(statusword(snap, n) & 0x6F == want for n in m.ids):
                    break
            else:
                raise AssertionError(f"controlword 0x{cw:02X}: statuswords {[hex(statusword(snap, n)) for n in m.ids]}, want 0x{want:02X}")
            seq.append(f"0x{cw:02X}->0x{statusword(snap, m.ids[0]):04X}")
        snap = m.cycle(0x0F, 0)
        report.append("enable: " + ", ".join(seq))
        assert not m.aborts, f"SDO aborts from the emulator: {m.aborts}"
        return m, emu, report
    except BaseException:
        m.close()
        common.stop(emu)
        raise


def test_python_canopen_master_drives_the_emulator(tmp):
    fifo = tmp / "emu.fifo"
    m, emu, report = bring_up(tmp, 5000 if common.emulated_cpu() else 500, control=fifo)
    try:
        for line in report:
            say("  " + line)
        # Torque: per axis +1 N·m for 20 periods then -1 N·m for 20, the others at zero. The
        # TPDO2 torque actual must be the commanded per mille (the drive's resolution, 0.127
        # N·m), and the axis must move in the torque's direction (M(q)^-1 has a positive diagonal).
        step = round(1.0 / NM_PER_PERMILLE)
        assert abs(step * NM_PER_PERMILLE - 1.0) <= NM_PER_PERMILLE / 2
        for axis, n in enumerate(m.ids):
            q0 = m.cycle(0x0F, 0)[n][0x6064]
            tq = [0] * len(m.ids)
            tq[axis] = step
            for _ in range(20):
                snap = m.cycle(0x0F, tq)
            actual = snap[n][0x6077]
            snap = m.cycle(0x0F, [-t for t in tq])
            q1 = snap[n][0x6064]
            for _ in range(19):
                m.cycle(0x0F, [-t for t in tq])
            for _ in range(5):
                snap = m.cycle(0x0F, 0)
            assert actual == step, f"node {n}: torque actual {actual} per mille after commanding {step}"
            assert q1 > q0, f"node {n}: +{step * NM_PER_PERMILLE:.3f} N·m did not move the axis forward ({q0} -> {q1})"
            say(f"  node {n}: {step} per mille ({step * NM_PER_PERMILLE:.3f} N·m for 1 N·m) -> torque actual {actual}, "
                f"position {q0} -> {q1} increments (+{(q1 - q0) * 360 / (1 << 20):.3f} deg)")
        # Position round trip: the TPDO position equals an SDO read of 0x6064 between SYNCs.
        snap = m.cycle(0x0F, 0)
        for n in m.ids:
            p = m.sdo(n, 0x6064)
            assert p == snap[n][0x6064], f"node {n}: 0x6064 by SDO {p} != TPDO {snap[n][0x6064]}"
            t = m.sdo(n, 0x6071)
            assert t == 0, f"node {n}: 0x6071 read back {t}"
        # EMCY: the emulator faults node 2 with 0x2310.
        target = m.ids[1]
        m.nodes[target].emcy.reset()
        with open(fifo, "w") as f:
            f.write(f"emcy {target} 0x2310\n")
        for _ in range(50):
            snap = m.cycle(0x0F, 0)
            if statusword(snap, target) & 0x4F == 0x08:
                break
        err = wait_emcy(m.nodes[target], 0x2310, 5)
        assert err is not None, f"no EMCY 0x2310 from node {target}: {m.nodes[target].emcy.log}"
        assert err.register & 0x01, f"EMCY error register 0x{err.register:02X} without the generic error bit"
        assert statusword(snap, target) & 0x4F == 0x08, f"node {target}: statusword 0x{statusword(snap, target):04X} not fault"
        assert m.sdo(target, 0x603F) == 0x2310, f"node {target}: 0x603F is not 0x2310"
        others = [n for n in m.ids if n != target]
        assert all(statusword(snap, n) & 0x6F == 0x27 for n in others), "the other nodes left operation enabled"
        say(f"  EMCY from node {target}: code 0x{err.code:04X}, register 0x{err.register:02X}, "
            f"statusword 0x{statusword(snap, target):04X}")
        # Fault reset (rising edge of bit 7) -> switch on disabled.
        cws = [0x0F] * len(m.ids)
        cws[1] = 0x80
        for _ in range(10):
            snap = m.cycle(cws, 0)
            if statusword(snap, target) & 0x4F == 0x40:
                break
        assert statusword(snap, target) & 0x4F == 0x40, f"fault reset: statusword 0x{statusword(snap, target):04X}"
        assert not m.aborts, f"SDO aborts from the emulator: {m.aborts}"
    finally:
        m.close()
        common.stop(emu)


def test_silent_python_canopen_master_trips_the_emulated_drives(tmp):
    """The master stops SYNC and its heartbeat: every emulated drive's heartbeat consumer
    (0x1016:01 = node 0x7F, consumer_ms) trips: EMCY 0x8130, 0x6007 = 1 -> fault, and NMT
    pre-operational (heartbeat 0x7F)."""
    consumer_ms = 1500 if common.emulated_cpu() else 300
    m, emu, report = bring_up(tmp, consumer_ms)
    try:
        for _ in range(20):
            m.cycle(0x0F, 0)
        for node in m.nodes.values():
            node.emcy.reset()
        m.stop_heartbeat()
        silent_at = time.monotonic()
        for n in m.ids:
            err = wait_emcy(m.nodes[n], 0x8130, consumer_ms / 1000 + 10)
            assert err is not None, f"node {n}: no EMCY 0x8130 after the master fell silent"
        tripped = time.monotonic() - silent_at
        time.sleep(0.3)
        for n in m.ids:
            sw = m.sdo(n, 0x6041)
            assert sw & 0x4F == 0x08, f"node {n}: statusword 0x{sw:04X} is not fault (0x6007 = 1)"
            states = [s for t, s in m.heard[n] if t > silent_at]
            assert states and states[-1] == 0x7F, f"node {n}: heartbeat states after the trip {states}, want 0x7F"
            assert m.sdo(n, 0x603F) == 0x8130, f"node {n}: 0x603F not 0x8130"
        say(f"  all {len(m.ids)} drives: EMCY 0x8130 within {tripped:.2f} s of silence "
            f"(consumer {consumer_ms} ms), statusword fault, NMT pre-operational")
    finally:
        m.close()
        common.stop(emu)


TESTS = [test_python_canopen_master_drives_the_emulator,
         test_silent_python_canopen_master_trips_the_emulated_drives]
