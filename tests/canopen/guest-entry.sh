#!/bin/sh
# Guest side of scripts/canopen-interop.sh, run by the vcan VM's busybox /init (see
# scripts/vcan-tests.sh): the Debian Python root filesystem is unpacked under /py; give it
# /proc, /sys, /dev and a fresh /tmp, then run the tests in it (same network namespace,
# so vcan0 is there). Arguments: test names for run.py.
R=/py
[ -x $R/usr/bin/python3 ] || { echo "canopen-interop: no Python root filesystem at $R (initramfs incomplete)"; exit 2; }
mount --bind /proc $R/proc || exit 2
mount --bind /sys $R/sys || exit 2
mount --bind /dev $R/dev || exit 2
mount -t tmpfs tmp $R/tmp || exit 2
chroot $R /usr/bin/python3 -u /opt/dualv-canopen/run.py "$@"
rc=$?
umount $R/tmp $R/dev $R/sys $R/proc 2>/dev/null
exit $rc
