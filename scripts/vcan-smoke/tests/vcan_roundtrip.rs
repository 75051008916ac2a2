//! One frame, two raw CAN sockets, one interface: the end-to-end check that the
//! vcan test path (native `vcan0` or the throw-away VM) really works.
//!
//! Run it through `scripts/vcan-tests.sh`, which sets `DUALV_VCAN_IFACE`. Without
//! that variable the test fails instead of passing vacuously.

use std::ffi::CString;
use std::io;
use std::mem::{size_of, zeroed};

/// A raw CAN socket bound to one interface; closed on drop.
struct RawCan(libc::c_int);

impl RawCan {
    fn open(ifindex: libc::c_int) -> io::Result<Self> {
        // SAFETY: plain syscall wrappers; every pointer passed points to a live,
        // correctly sized local.
        unsafe {
            let fd = libc::socket(
                libc::AF_CAN,
                libc::SOCK_RAW | libc::SOCK_CLOEXEC,
                libc::CAN_RAW,
            );
            if fd < 0 {
                return Err(io::Error::last_os_error());
            }
            let sock = RawCan(fd);
            let mut addr: libc::sockaddr_can = zeroed();
            addr.can_family = libc::AF_CAN as libc::sa_family_t;
            addr.can_ifindex = ifindex;
            let rc = libc::bind(
                fd,
                (&raw const addr).cast::<libc::sockaddr>(),
                size_of::<libc::sockaddr_can>() as libc::socklen_t,
            );
            if rc < 0 {
                return Err(io::Error::last_os_error());
            }
            // Never hang the VM: a lost frame must fail the test within seconds.
            let tv = libc::timeval {
                tv_sec: 5,
                tv_usec: 0,
            };
            let rc = libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                libc::SO_RCVTIMEO,
                (&raw const tv).cast::<libc::c_void>(),
                size_of::<libc::timeval>() as libc::socklen_t,
            );
            if rc < 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(sock)
        }
    }

    fn send(&self, frame: &libc::can_frame) -> io::Result<()> {
        // SAFETY: `frame` is a valid can_frame of exactly CAN_MTU bytes.
        let n = unsafe {
            libc::write(
                self.0,
                (frame as *const libc::can_frame).cast(),
                libc::CAN_MTU,
            )
        };
        match n {
            n if n < 0 => Err(io::Error::last_os_error()),
            n if n as usize != libc::CAN_MTU => {
                Err(io::Error::other(format!("short write: {n} bytes")))
            }
            _ => Ok(()),
        }
    }

    fn recv(&self) -> io::Result<libc::can_frame> {
        // SAFETY: can_frame is plain old data; the kernel fills at most CAN_MTU bytes.
        unsafe {
            let mut frame: libc::can_frame = zeroed();
            let n = libc::read(self.0, (&raw mut frame).cast(), libc::CAN_MTU);
            match n {
                n if n < 0 => Err(io::Error::last_os_error()),
                n if n as usize != libc::CAN_MTU => {
                    Err(io::Error::other(format!("short read: {n} bytes")))
                }
                _ => Ok(frame),
            }
        }
    }
}

impl Drop for RawCan {
    fn drop(&mut self) {
        // SAFETY: we own the descriptor.
        unsafe {
            libc::close(self.0);
        }
    }
}

#[test]
fn raw_frame_goes_from_one_socket_to_another() {
    let iface = std::env::var("DUALV_VCAN_IFACE")
        .expect("DUALV_VCAN_IFACE is not set: run this through scripts/vcan-tests.sh");
    let cname = CString::new(iface.clone()).expect("interface name has a NUL byte");
    // SAFETY: cname is a valid NUL-terminated string.
    let ifindex = unsafe { libc::if_nametoindex(cname.as_ptr()) };
    assert!(
        ifindex != 0,
        "no interface {iface:?}: {}",
        io::Error::last_os_error()
    );
    let ifindex = ifindex as libc::c_int;

    let tx = RawCan::open(ifindex)
        .unwrap_or_else(|e| panic!("socket(AF_CAN, SOCK_RAW, CAN_RAW) on {iface}: {e}"));
    let rx =
        RawCan::open(ifindex).unwrap_or_else(|e| panic!("second raw CAN socket on {iface}: {e}"));

    // An RPDO1-like frame for node 3: controlword 0x000F, target torque -100 ‰.
    let payload = [0x0F, 0x00, 0x9C, 0xFF];
    // SAFETY: can_frame is plain old data; all-zero is a valid value.
    let mut frame: libc::can_frame = unsafe { zeroed() };
    frame.can_id = 0x203;
    frame.can_dlc = payload.len() as u8;
    frame.data[..payload.len()].copy_from_slice(&payload);
    tx.send(&frame)
        .unwrap_or_else(|e| panic!("send on {iface}: {e}"));

    let got = rx
        .recv()
        .unwrap_or_else(|e| panic!("receive on {iface} (5 s timeout): {e}"));
    assert_eq!(got.can_id, 0x203, "CAN id");
    assert_eq!(got.can_dlc, 4, "DLC");
    assert_eq!(&got.data[..4], &payload, "payload");
    println!("vcan-smoke: frame 0x203 [0F 00 9C FF] went across {iface} (ifindex {ifindex})");
}
