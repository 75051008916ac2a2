"""CiA 402 drives built on python-canopen: each one a `canopen.LocalNode` (python-canopen's
SDO server, its PDO maps and its NMT slave with the heartbeat producer) with the object
dictionary of `od402`, a CiA 402 state machine run from the controlword, cyclic
synchronous torque on a load model, and a record of everything the master did to it.

What a drive checks like a strict real one (and answers with an SDO abort, which the
tests count): PDO mapping changes while the PDO is valid or while its count is not 0
(0x06010000), unmappable or wrongly sized entries (0x06040041), a mapping longer than
8 bytes (0x06040042), transmission types 241..251 and unknown modes / options
(0x06090030), read-only objects (python-canopen: 0x06010002), unknown objects
(0x06020000) and sub-indices (0x06090011).

The load: the four drives share one `ChainLoad`, the robot's closed chain reduced to its
plate (pose x = (x, y, theta)): joint angles q = IK(x) always, so the chain stays closed;
joint torques act through the inverse Jacobian (f = Jinv^T tau), the mass is
Jinv^T I_a Jinv + diag(m, m, I) with viscous joint friction, stepped once per SYNC by the
SYNC period (semi-implicit Euler). A drive's torque is its target torque (per mille of
0x6076) while operation enabled in NMT operational and CST, zero otherwise. 0x6064
position in increments of `increments_per_rev`, 0x606C velocity in increments/s.
(Four independent inertias are not enough: the master projects its torques onto the
chain's three degrees of freedom, so the fourth, which only the mechanism holds, drifts
until the redundant-encoder check trips; seen in the first runs.)
"""

import math
import struct
import threading
import time

import canopen
from canopen.sdo.exceptions import SdoAbortedError

import od402


def common_bus_type():
    # python-can interface: socketcan on vcan; "virtual" for an in-process self-check
    return __import__("os").environ.get("DUALV_CANOPEN_BUSTYPE", "socketcan")

# CiA 402 states and their statusword bits (mask 0x6F; bit 4 voltage enabled, bit 9 remote).
SOD, RTSO, SO, OE, QSA, FRA, FAULT = ("switch on disabled", "ready to switch on", "switched on",
                                      "operation enabled", "quick stop active",
                                      "fault reaction active", "fault")
STATUS = {SOD: 0x0040, RTSO: 0x0031, SO: 0x0033, OE: 0x0037, QSA: 0x0017, FRA: 0x001F, FAULT: 0x0018}
REMOTE = 0x0200
FOLLOWING = 0x1000   # bit 12 in CST operation enabled: the drive follows the target torque
MODE_CST = 10

ABORT_UNSUPPORTED = 0x06010000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_VALUE_RANGE = 0x06090030
ABORT_VALUE_HIGH = 0x06090031


class ChainLoad:
    """The Dual-V's closed chain reduced to the plate: state x = [x, y, theta], xdot."""

    def __init__(self, cfg):
        g, p = cfg["geometry"], cfg["plant"]
        self.A = g["base_joints_m"]
        self.sigma = g["working_modes"]
        self.half = g["plate_joint_spacing_m"] / 2
        self.lp, self.ld = g["crank_length_m"], g["coupler_length_m"]
        self.Ia = p["crank_inertia_kgm2"]
        self.mass = (p["plate_mass_kg"], p["plate_mass_kg"], p["plate_inertia_kgm2"])
        self.b = p["viscous_friction_nms_per_rad"]
        self.x = [0.0, 0.0, 0.0]
        self.xd = [0.0, 0.0, 0.0]
        self.q = self.ik(self.x)
        self.qd = [0.0] * 4
        self.J = None
        self.tau = [0.0] * 4      # N·m per joint, set by the drives for the coming period

    def ik(self, x):
        c, s = math.cos(x[2]), math.sin(x[2])
        out = []
        for leg in range(4):
            lx = -self.half if leg < 2 else self.half
            vx = x[0] + c * lx - self.A[leg][0]
            vy = x[1] + s * lx - self.A[leg][1]
            h = math.hypot(vx, vy)
            cosv = max(-1.0, min(1.0, (self.lp ** 2 + h * h - self.ld ** 2) / (2 * self.lp * h)))
            out.append(math.atan2(vy, vx) + self.sigma[leg] * math.acos(cosv))
        return out

    def jinv(self, x, q=None, eps=1e-7):
        q = q if q is not None else self.ik(x)
        cols = []
        for k in range(3):
            a = list(x)
            a[k] += eps
            qa = self.ik(a)
            cols.append([(qa[i] - q[i]) / eps for i in range(4)])
        return [[cols[k][i] for k in range(3)] for i in range(4)]   # 4 x 3: dq/dx

    def step(self, dt):
        J = self.J if self.J is not None else self.jinv(self.x)
        qd = [sum(J[i][k] * self.xd[k] for k in range(3)) for i in range(4)]
        tj = [self.tau[i] - self.b * qd[i] for i in range(4)]
        f = [sum(J[i][k] * tj[i] for i in range(4)) for k in range(3)]
        M = [[self.Ia * sum(J[i][r] * J[i][c] for i in range(4)) + (self.mass[r] if r == c else 0.0)
              for c in range(3)] for r in range(3)]
        xdd = solve3(M, f)
        self.xd = [self.xd[k] + xdd[k] * dt for k in range(3)]
        self.x = [self.x[k] + self.xd[k] * dt for k in range(3)]
        self.q = self.ik(self.x)
        # (one-sided differences from q: 4 IK evaluations per step, not 7; under the VM's
        # emulated floating point every one counts)
        self.J = self.jinv(self.x, self.q)
        self.qd = [sum(self.J[i][k] * self.xd[k] for k in range(3)) for i in range(4)]


def solve3(M, f):
    def det(m):
        return (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
                - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
                + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))
    d = det(M)
    out = []
    for k in range(3):
        m = [row[:] for row in M]
        for r in range(3):
            m[r][k] = f[r]
        out.append(det(m) / d)
    return out


class Log:
    """Every event of every drive, in arrival order, with a monotonic time stamp."""

    def __init__(self):
        self.lock = threading.Lock()
        self.events = []

    def add(self, node, kind, **kw):
        with self.lock:
            self.events.append(dict(t=time.monotonic(), node=node, kind=kind, **kw))

    def of(self, node=None, kind=None):
        with self.lock:
            return [e for e in self.events
                    if (node is None or e["node"] == node) and (kind is None or e["kind"] == kind)]


def sdo_request_kind(data):
    ccs = data[0] & 0xE0
    return {0x20: "download", 0x40: "upload", 0x00: "download-segment", 0x60: "upload-segment",
            0x80: "client-abort", 0xC0: "block-download", 0xA0: "block-upload"}.get(ccs, "other")


class PyDrive:
    def __init__(self, network, node_id, log, load, axis, period_s, with_heartbeat_consumer=True,
                 increments_per_rev=1 << 20):
        self.id = node_id
        self.log = log
        self.lock = threading.RLock()
        self.period = period_s
        self.incr = increments_per_rev
        self.load, self.axis = load, axis
        self.state = SOD
        self.cw = 0
        self.target = 0          # 0x6071 as actuated (per mille)
        self.applied = 0         # torque applied during the current period (per mille)
        self.mode = 0
        self.error_code = 0
        self.error_register = 0
        self.abort_option = 1
        self.silent = False
        self.hb_master = None    # (node id, time ms) from 0x1016:01
        self.hb_last = None
        self.hb_tripped = False
        self.syncs = 0
        self.sync_s = 0.0
        self.tpdo_counts = {}
        self.rpdo_latched = {}
        self.received = []       # (sync number, controlword, target torque) per actuated RPDO
        self.sent_positions = [] # (sync number, position increments) per TPDO with 0x6064
        self.has_consumer = with_heartbeat_consumer
        self.od = od402.build(node_id, with_heartbeat_consumer)
        self.node = canopen.LocalNode(node_id, self.od)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        sdo = self.node.sdo
        orig_request, orig_abort = sdo.on_request, sdo.abort

        def on_request(can_id, data, timestamp):
            if self.silent:
                return
            data = bytes(data)
            idx, sub = struct.unpack_from("<HB", data, 1) if len(data) >= 4 else (None, None)
            kind = sdo_request_kind(data)
            if kind in ("download-segment", "upload-segment"):
                idx, sub = sdo._index, sdo._subindex
            log.add(self.id, "sdo", op=kind, index=idx, sub=sub, data=data.hex())
            with self.lock:
                orig_request(can_id, data, timestamp)

        def abort(abort_code=0x08000000):
            log.add(self.id, "abort", index=sdo._index, sub=sdo._subindex, code=abort_code)
            orig_abort(abort_code)

        sdo.on_request = on_request   # before add_node: the network subscribes this attribute
        sdo.abort = abort
        self.network = network
        network.add_node(self.node)
        network.subscribe(0, self._on_nmt)          # after the NMT slave's own handler
        network.subscribe(0x80, self._on_sync)
        # Power on: boot-up message, then pre-operational (NMT slave; heartbeat per 0x1017).
        self.node.nmt.send_command(0x81)
        self.node.nmt.send_command(0x80)
        log.add(self.id, "boot")

    # ---------------------------------------------------------------- object dictionary
    def _on_read(self, index, subindex, od):
        with self.lock:
            return {0x6041: self.statusword(), 0x6064: self.position_increments(),
                    0x606C: int(round(self.load.qd[self.axis] * self.incr / (2 * math.pi))),
                    0x6077: self.applied, 0x6061: self.mode, 0x603F: self.error_code,
                    0x1001: self.error_register, 0x6040: self.cw, 0x6071: self.target,
                    0x6060: self.mode, 0x6007: self.abort_option}.get(index)

    def _stored(self, index, sub):
        return self.node.sdo[index][sub].raw   # (PDO records only: data store or default)

    def _on_write(self, index, subindex, od, data):
        value = od.decode_raw(bytes(data))
        self.log.add(self.id, "write", index=index, sub=subindex, value=value)
        with self.lock:
            if 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
                self._check_mapping(index, subindex, value)
            elif 0x1400 <= index <= 0x1403 or 0x1800 <= index <= 0x1803:
                if subindex == 2 and 241 <= value <= 251:
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                if subindex == 1:
                    old = self._stored(index, 1)
                    if not old & 0x80000000 and not value & 0x80000000 and (old ^ value) & 0x7FF:
                        raise SdoAbortedError(ABORT_VALUE_RANGE)  # new id on a valid PDO
            elif index == 0x6060:
                if value not in (8, 9, 10):
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                self.mode = value
            elif index == 0x6007:
                if value not in (0, 1, 2, 3):
                    raise SdoAbortedError(ABORT_VALUE_RANGE)
                self.abort_option = value
            elif index == 0x1016 and subindex == 1:
                master, ms = (value >> 16) & 0x7F, value & 0xFFFF
                if self.hb_master:
                    self.network.unsubscribe(0x700 + self.hb_master[0], self._on_master_heartbeat)
                self.hb_master = (master, ms) if master and ms else None
                self.hb_last, self.hb_tripped = None, False
                if self.hb_master:
                    self.network.subscribe(0x700 + master, self._on_master_heartbeat)
            elif index == 0x6040:
                self._controlword(value)
            elif index == 0x6071:
                self.target = value

    def _check_mapping(self, index, sub, value):
        rpdo = index < 0x1A00
        com = index - 0x200 if rpdo else index - 0x200
        if not self._stored(com, 1) & 0x80000000:
            raise SdoAbortedError(ABORT_UNSUPPORTED)     # mapping of a valid PDO
        if sub == 0:
            if value > 8:
                raise SdoAbortedError(ABORT_VALUE_HIGH)
            bits = sum(self._stored(index, k) & 0xFF for k in range(1, value + 1))
            if bits > 64:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
            return
        if self._stored(index, 0) != 0:
            raise SdoAbortedError(ABORT_UNSUPPORTED)     # entries only while the count is 0
        if value == 0:
            return
        obj, bits = (value >> 16, (value >> 8) & 0xFF), value & 0xFF
        table = od402.RPDO_MAPPABLE if rpdo else od402.TPDO_MAPPABLE
        if table.get(obj) != bits:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    # ---------------------------------------------------------------- CiA 402
    def statusword(self):
        sw = STATUS[self.state] | REMOTE
        if self.state == OE and self.mode == MODE_CST:
            sw |= FOLLOWING
        return sw

    def position_increments(self):
        return int(round(self.load.q[self.axis] * self.incr / (2 * math.pi)))

    def _set_state(self, s, why):
        if s != self.state:
            self.log.add(self.id, "state", state=s, was=self.state, why=why)
            self.state = s

    def _controlword(self, cw):
        old, self.cw = self.cw, cw
        if cw != old:
            self.log.add(self.id, "cw", value=cw)
        s = self.state
        if s == FAULT:
            if cw & 0x80 and not old & 0x80:
                self.error_code = 0
                self.error_register = 0
                self.node.emcy.reset()
                self._set_state(SOD, "fault reset")
            return
        if cw & 0x80:
            return
        if cw & 0x02 == 0:                                   # disable voltage
            self._set_state(SOD, "disable voltage")
        elif cw & 0x04 == 0:                                 # quick stop
            self._set_state(QSA if s == OE else SOD, "quick stop")
        elif cw & 0x0F == 0x06:                              # shutdown
            if s in (SOD, SO, OE):
                self._set_state(RTSO, "shutdown")
        elif cw & 0x0F == 0x07:                              # switch on / disable operation
            if s in (RTSO, OE):
                self._set_state(SO, "switch on")
        elif cw & 0x0F == 0x0F:                              # enable operation
            if s in (SO, QSA):
                self._set_state(OE, "enable operation")

    def fault(self, code, register=0x01):
        """CiA 402 transition 13 (through fault reaction active) and an EMCY."""
        with self.lock:
            self.error_code = code
            self.error_register |= register
            self._set_state(FAULT, f"fault 0x{code:04X}")
            self.node.emcy.send(code, self.error_register)
            self.log.add(self.id, "emcy", code=code)

    def go_silent(self):
        with self.lock:
            self.silent = True
            self.node.nmt.stop_heartbeat()
            self.log.add(self.id, "silent")

    # ---------------------------------------------------------------- NMT, SYNC, PDO
    def _on_nmt(self, can_id, data, timestamp):
        cmd, node = data[0], data[1]
        if node not in (0, self.id) or self.silent:
            return
        self.log.add(self.id, "nmt", cmd=cmd, state=self.node.nmt.state)
        with self.lock:
            if cmd in (0x81, 0x82):                 # reset: boot-up again, then pre-operational
                # reset node: every object to its default; reset communication: 0x1000-0x1FFF
                for index in [i for i in self.node.data_store if cmd == 0x81 or i < 0x2000]:
                    del self.node.data_store[index]
                if cmd == 0x81:
                    self.mode, self.abort_option = 0, 1
                self.hb_master = None
                self._set_state(SOD, "NMT reset")
                self.node.nmt.send_command(0x81)
                self.node.nmt.send_command(0x80)
            elif cmd == 0x01:
                self._load_pdos()
            elif cmd in (0x02, 0x80):
                if self.state in (OE, QSA):
                    self._set_state(SOD, "NMT left operational")

    def _load_pdos(self):
        """NMT start: take the PDO configuration the master wrote (python-canopen's PdoMap.read
        from this node's own SDO server)."""
        for pdos in (self.node.rpdo, self.node.tpdo):
            for m in pdos.map.values():
                if m.enabled and m.cob_id is not None:
                    try:
                        self.network.unsubscribe(m.cob_id, m.on_message)
                    except (KeyError, ValueError):
                        pass
                m.read(from_od=False)
                if pdos is self.node.rpdo and self._on_rpdo not in m.callbacks:
                    m.add_callback(self._on_rpdo)
        self.log.add(self.id, "pdo-config",
                     rpdo=[(m.cob_id, m.enabled, m.trans_type, [(v.index, v.length) for v in m.map])
                           for m in self.node.rpdo.map.values()],
                     tpdo=[(m.cob_id, m.enabled, m.trans_type, [(v.index, v.length) for v in m.map])
                           for m in self.node.tpdo.map.values()])

    def _on_rpdo(self, m):
        if self.silent or self.node.nmt.state != "OPERATIONAL":
            return
        with self.lock:
            if len(m.data) != m.length // 8:
                self.node.emcy.send(0x8210 if len(m.data) < m.length // 8 else 0x8220, 0x10)
                self.log.add(self.id, "emcy", code=0x8210)
                return
            values = {(v.index, v.subindex): v.raw for v in m.map}
            if m.trans_type is not None and m.trans_type <= 240:
                self.rpdo_latched.update(values)
            else:
                self._actuate(values)

    def _actuate(self, values):
        if (0x6040, 0) in values:
            self._controlword(values[(0x6040, 0)])
        if (0x6071, 0) in values:
            self.target = values[(0x6071, 0)]
        if (0x6060, 0) in values:
            self.mode = values[(0x6060, 0)]
        self.received.append((self.syncs, self.cw, self.target))

    def _on_sync(self, can_id, data, timestamp):
        t0 = time.perf_counter()
        try:
            self._sync(data)
        finally:
            self.sync_s += time.perf_counter() - t0

    def _sync(self, data):
        if self.silent:
            return
        with self.lock:
            self.syncs += 1
            operational = self.node.nmt.state == "OPERATIONAL"
            # 1. the load has moved under the torques of the period that just ended
            #    (DriveSet steps it before the drives see this SYNC); 2. the RPDOs received since the last SYNC take effect
            if self.rpdo_latched:
                values, self.rpdo_latched = self.rpdo_latched, {}
                self._actuate(values)
            self.applied = (max(-1000, min(1000, self.target))
                            if operational and self.state == OE and self.mode == MODE_CST else 0)
            self.load.tau[self.axis] = self.applied * od402.RATED_TORQUE_MNM / 1e6
            if not operational:
                return
            # 3. the synchronous TPDOs sample the drive
            for n, m in self.node.tpdo.map.items():
                if not m.enabled or m.trans_type is None or not 1 <= m.trans_type <= 240:
                    continue
                c = self.tpdo_counts.get(n, 0) + 1
                self.tpdo_counts[n] = c
                if c % m.trans_type:
                    continue
                for v in m.map:
                    v.raw = self._on_read(v.index, v.subindex, v.od)
                    if v.index == 0x6064:
                        self.sent_positions.append((self.syncs, v.raw))
                m.transmit()

    def _on_master_heartbeat(self, can_id, data, timestamp):
        with self.lock:
            self.hb_last = time.monotonic()

    def check_heartbeat(self, now):
        """The heartbeat consumer (0x1016): on a timeout EMCY 0x8130, the abort connection
        option (0x6007), and NMT pre-operational (the CiA 301 0x1029 default)."""
        with self.lock:
            if self.silent or not self.hb_master or self.hb_last is None or self.hb_tripped:
                return
            if (now - self.hb_last) * 1000.0 <= self.hb_master[1]:
                return
            self.hb_tripped = True
            self.log.add(self.id, "heartbeat-timeout", master=self.hb_master[0])
            opt = self.abort_option
            if opt == 1 and self.state in (RTSO, SO, OE):
                self.fault(0x8130, 0x11)
            else:
                self.node.emcy.send(0x8130, self.error_register | 0x11)
                self.log.add(self.id, "emcy", code=0x8130)
                if opt == 2:
                    self._set_state(SOD, "abort connection: disable voltage")
                elif opt == 3 and self.state == OE:
                    self._set_state(QSA, "abort connection: quick stop")
            if self.node.nmt.state == "OPERATIONAL":
                self.node.nmt.send_command(0x80)


class DriveSet:
    """Four (or more) python-canopen drives on one python-canopen Network, with a heartbeat
    consumer watchdog thread."""

    def __init__(self, iface, cfg, with_heartbeat_consumer=True):
        self.log = Log()
        self.period = 1.0 / cfg["control"]["rate_hz"]
        self.load = ChainLoad(cfg)
        self.network = canopen.Network()
        self.network.connect(interface=common_bus_type(), channel=iface)
        # Subscribed before the drives: at each SYNC the load steps first, then each drive
        # actuates its RPDOs and samples its TPDOs (the emulator's order).
        self.network.subscribe(0x80, self._on_sync)
        self.syncs, self.plant_s, self.last_sync, self.sync_gap_max = 0, 0.0, None, 0.0
        self.drives = {n: PyDrive(self.network, n, self.log, self.load, axis, self.period,
                                  with_heartbeat_consumer,
                                  cfg["can"]["encoder_increments_per_rev"])
                       for axis, n in enumerate(cfg["can"]["node_ids"])}
        self._stop = threading.Event()
        self._watch = threading.Thread(target=self._watchdog, daemon=True)
        self._watch.start()

    def _on_sync(self, can_id, data, timestamp):
        t0 = time.perf_counter()
        if self.last_sync is not None:
            self.sync_gap_max = max(self.sync_gap_max, t0 - self.last_sync)
        self.last_sync = t0
        self.load.step(self.period)
        self.plant_s += time.perf_counter() - t0
        self.syncs += 1

    def timing(self):
        """Where a SYNC's time goes in the drives (printed by the tests: the VM is slow)."""
        drive_s = sum(d.sync_s for d in self.drives.values())
        n = max(self.syncs, 1)
        return (f"python drives: {self.syncs} SYNCs, load step {self.plant_s / n * 1e3:.2f} ms, "
                f"four drives' SYNC handling {drive_s / n * 1e3:.2f} ms per SYNC, "
                f"longest gap between SYNCs {self.sync_gap_max * 1e3:.0f} ms")

    def _watchdog(self):
        while not self._stop.wait(0.02):
            now = time.monotonic()
            for d in self.drives.values():
                d.check_heartbeat(now)

    def close(self):
        self._stop.set()
        self._watch.join(1)
        for d in self.drives.values():
            d.node.nmt.stop_heartbeat()
        self.network.check()
        self.network.disconnect()
