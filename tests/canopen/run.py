"""Runs the CANopen interoperability tests (scripts/canopen-interop.sh starts this, natively
or in the VM). Arguments: test names to run (default all); --list prints them.
Prints `CANOPEN-TEST pass|fail NAME (SECONDS s)` per test and exits 1 if any failed."""

import logging
import os
import pathlib
import shutil
import sys
import tempfile
import time
import traceback

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

import canopen  # noqa: E402
import can  # noqa: E402

import test_drives  # noqa: E402
import test_master  # noqa: E402

TESTS = test_master.TESTS + test_drives.TESTS


def pin_off_the_control_cpu():
    """The shipped configuration pins dualvd's SCHED_FIFO control thread to CPU 1. In the
    2-CPU VM (TCG) a Python thread left on that CPU gets only the RT throttling's 5 %: the
    python-canopen drives then answered a SYNC after 0.5-1 s (first runs). Keep this
    process (and so its threads) on the other CPUs; dualvd is spawned with all CPUs
    (common.spawn)."""
    cpus = os.sched_getaffinity(0)
    if len(cpus) > 1 and 1 in cpus:
        os.sched_setaffinity(0, cpus - {1})
        print(f"CANOPEN-INTEROP python pinned to CPU(s) {sorted(cpus - {1})} (dualvd's control thread: CPU 1)", flush=True)


def main(argv):
    names = [t.__name__ for t in TESTS]
    if "--list" in argv:
        print("\n".join(names))
        return 0
    unknown = [a for a in argv if a not in names]
    if unknown:
        print(f"unknown test(s): {unknown}; known: {names}")
        return 64
    chosen = [t for t in TESTS if not argv or t.__name__ in argv]
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    pin_off_the_control_cpu()
    print(f"CANOPEN-INTEROP python-canopen {canopen.__version__}, python-can {can.__version__}, "
          f"Python {sys.version.split()[0]}; {len(chosen)} test(s)", flush=True)
    failed = []
    t_all = time.monotonic()
    for t in chosen:
        tmp = pathlib.Path(tempfile.mkdtemp(prefix=f"canopen-{t.__name__[:30]}-"))
        print(f"CANOPEN-TEST-START {t.__name__}", flush=True)
        t0 = time.monotonic()
        try:
            t(tmp)
        except BaseException as e:  # noqa: BLE001 (a test's failure of any kind is reported)
            dt = time.monotonic() - t0
            traceback.print_exc()
            print(f"CANOPEN-TEST fail {t.__name__} ({dt:.1f} s): {str(e).splitlines()[0] if str(e) else type(e).__name__}",
                  flush=True)
            failed.append(t.__name__)
            if isinstance(e, KeyboardInterrupt):
                break
        else:
            print(f"CANOPEN-TEST pass {t.__name__} ({time.monotonic() - t0:.1f} s)", flush=True)
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"CANOPEN-INTEROP {len(chosen) - len(failed)} passed, {len(failed)} failed "
          f"in {time.monotonic() - t_all:.1f} s" + (f": {' '.join(failed)}" if failed else ""), flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
