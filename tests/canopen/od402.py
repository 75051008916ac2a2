"""The object dictionary of a CiA 402 servo drive in cyclic synchronous torque mode, built
with python-canopen's objectdictionary classes (no EDS parser involved, so what the drive
offers is exactly this table; `export_eds` writes it as an EDS for reference).

Objects (CiA 301 / CiA 402): 0x1000 device type, 0x1001 error register, 0x1008/0x1009/
0x100A names and versions (strings: segmented SDO upload), 0x1016 heartbeat consumer,
0x1017 heartbeat producer, 0x1018 identity, 0x1400-0x1403 / 0x1600-0x1603 RPDO
communication and mapping, 0x1800-0x1803 / 0x1A00-0x1A03 TPDO communication and mapping,
0x603F error code, 0x6007 abort connection option, 0x6040 controlword, 0x6041 statusword,
0x6060 / 0x6061 modes of operation (display), 0x6064 position actual, 0x606C velocity
actual, 0x6071 target torque, 0x6072 max torque, 0x6076 rated torque, 0x6077 torque
actual, 0x6502 supported drive modes.

`with_heartbeat_consumer=False` leaves out 0x1016 and 0x6007 (a drive that cannot watch
the master: CiA 301 makes 0x1016 optional, CiA 402 makes 0x6007 optional).
"""

from canopen import objectdictionary as odm

U8, U16, U32 = odm.UNSIGNED8, odm.UNSIGNED16, odm.UNSIGNED32
I8, I16, I32 = odm.INTEGER8, odm.INTEGER16, odm.INTEGER32
VSTR = odm.VISIBLE_STRING

VENDOR_ID = 0x00DA1F00          # not a registered vendor id: a test drive
PRODUCT_CODE = 0x00000402
REVISION = 0x00020004           # python-canopen 2.4
DEVICE_NAME = "dualv python-canopen CiA 402 test drive"
HW_VERSION = "none (python-canopen LocalNode)"
SW_VERSION = "tests/canopen/pydrive.py, python-canopen 2.4.1"
RATED_TORQUE_MNM = 127000
SUPPORTED_MODES = 0x00000380    # bit 7 CSP, bit 8 CSV, bit 9 CST (only CST moves the load)

# Objects a PDO may map (index, sub) -> bits, as the drive's EDS would say PDOMapping=1.
RPDO_MAPPABLE = {(0x6040, 0): 16, (0x6071, 0): 16, (0x6060, 0): 8}
TPDO_MAPPABLE = {(0x6041, 0): 16, (0x6064, 0): 32, (0x606C, 0): 32, (0x6077, 0): 16,
                 (0x6061, 0): 8, (0x603F, 0): 16}


def _var(name, index, sub, dtype, access="rw", default=None, pdo=False):
    v = odm.ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.default = default
    v.pdo_mappable = pdo
    return v


def _record(od, name, index, members):
    rec = odm.ODRecord(name, index)
    for m in members:
        rec.add_member(m)
    od.add_object(rec)


def build(node_id, with_heartbeat_consumer=True):
    od = odm.ObjectDictionary()
    od.node_id = node_id
    add = od.add_object
    add(_var("Device type", 0x1000, 0, U32, "ro", 0x00020192))   # CiA 402, servo
    add(_var("Error register", 0x1001, 0, U8, "ro", 0, pdo=True))
    add(_var("Manufacturer device name", 0x1008, 0, VSTR, "const", DEVICE_NAME))
    add(_var("Manufacturer hardware version", 0x1009, 0, VSTR, "const", HW_VERSION))
    add(_var("Manufacturer software version", 0x100A, 0, VSTR, "const", SW_VERSION))
    if with_heartbeat_consumer:
        _record(od, "Consumer heartbeat time", 0x1016, [
            _var("Number of entries", 0x1016, 0, U8, "ro", 1),
            _var("Consumer heartbeat time 1", 0x1016, 1, U32, "rw", 0)])
    add(_var("Producer heartbeat time", 0x1017, 0, U16, "rw", 0))
    _record(od, "Identity object", 0x1018, [
        _var("Number of entries", 0x1018, 0, U8, "ro", 4),
        _var("Vendor-ID", 0x1018, 1, U32, "ro", VENDOR_ID),
        _var("Product code", 0x1018, 2, U32, "ro", PRODUCT_CODE),
        _var("Revision number", 0x1018, 3, U32, "ro", REVISION),
        _var("Serial number", 0x1018, 4, U32, "ro", 0x1000 + node_id)])
    # PDOs: the predefined connection set (CiA 301 §7.3.5) as defaults; mappings empty.
    for n in range(4):
        for com, mp, base, what in ((0x1400, 0x1600, 0x200, "RPDO"), (0x1800, 0x1A00, 0x180, "TPDO")):
            cob = (base + 0x100 * n + node_id) | 0x80000000  # not valid until configured
            subs = [_var("Highest sub-index supported", com + n, 0, U8, "const", 5 if what == "TPDO" else 2),
                    _var("COB-ID", com + n, 1, U32, "rw", cob),
                    _var("Transmission type", com + n, 2, U8, "rw", 254)]
            if what == "TPDO":
                subs += [_var("Inhibit time", com + n, 3, U16, "rw", 0),
                         _var("Event timer", com + n, 5, U16, "rw", 0)]
            _record(od, f"{what}{n + 1} communication parameter", com + n, subs)
            arr = [_var("Number of mapped objects", mp + n, 0, U8, "rw", 0)]
            arr += [_var(f"Mapping entry {k}", mp + n, k, U32, "rw", 0) for k in range(1, 9)]
            _record(od, f"{what}{n + 1} mapping parameter", mp + n, arr)
    add(_var("Error code", 0x603F, 0, U16, "ro", 0, pdo=True))
    if with_heartbeat_consumer:
        add(_var("Abort connection option code", 0x6007, 0, I16, "rw", 1))
    add(_var("Controlword", 0x6040, 0, U16, "rw", 0, pdo=True))
    add(_var("Statusword", 0x6041, 0, U16, "ro", 0, pdo=True))
    add(_var("Modes of operation", 0x6060, 0, I8, "rw", 0, pdo=True))
    add(_var("Modes of operation display", 0x6061, 0, I8, "ro", 0, pdo=True))
    add(_var("Position actual value", 0x6064, 0, I32, "ro", 0, pdo=True))
    add(_var("Velocity actual value", 0x606C, 0, I32, "ro", 0, pdo=True))
    add(_var("Target torque", 0x6071, 0, I16, "rw", 0, pdo=True))
    add(_var("Max torque", 0x6072, 0, U16, "rw", 1000))
    add(_var("Motor rated torque", 0x6076, 0, U32, "ro", RATED_TORQUE_MNM))
    add(_var("Torque actual value", 0x6077, 0, I16, "ro", 0, pdo=True))
    add(_var("Supported drive modes", 0x6502, 0, U32, "ro", SUPPORTED_MODES))
    return od


def export_eds(path, node_id=1, with_heartbeat_consumer=True):
    odm.export_od(build(node_id, with_heartbeat_consumer), path, doc_type="eds")
