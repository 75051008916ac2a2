//! SocketCAN transport (Linux only, `socketcan` 4.x `CanSocket`): a non-blocking raw CAN
//! socket whose `recv` waits with `ppoll` (nanosecond timeout; the crate's own
//! `read_frame_timeout` rounds to milliseconds, too coarse for a sub-millisecond TPDO
//! window). Error frames are enabled and decoded into [`BusError`]s. Receive filters are
//! installed once at set-up (`set_filters` allocates); nothing on the `send`/`recv` path
//! allocates.

use std::io;
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant};

use socketcan::{
    CanDataFrame, CanFrame as SockFrame, CanSocket, EmbeddedFrame, Socket, SocketOptions,
    StandardId,
};

use super::bus::{
    BusError, CAN_ERR_ACK, CAN_ERR_BUSERROR, CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_PROT,
    CAN_ERR_RESTARTED, CAN_ERR_TRX, CAN_ERR_TX_TIMEOUT, CanBus,
};
use crate::can::protocol::frame::CanFrame;

/// Error classes the socket subscribes to (everything but lost arbitration, which is
/// normal on a shared bus and can be frequent).
pub const ERROR_MASK: u32 = CAN_ERR_TX_TIMEOUT
    | CAN_ERR_CRTL
    | CAN_ERR_PROT
    | CAN_ERR_TRX
    | CAN_ERR_ACK
    | CAN_ERR_BUSOFF
    | CAN_ERR_BUSERROR
    | CAN_ERR_RESTARTED;

/// A classic CAN socket bound to one interface.
#[derive(Debug)]
pub struct SocketCanBus {
    sock: CanSocket,
    /// Extended-id data frames received and dropped.
    extended: u64,
    /// Remote frames received and dropped.
    remote: u64,
}

fn io_error(e: &io::Error) -> BusError {
    match e.raw_os_error() {
        Some(libc::ENOBUFS) | Some(libc::EAGAIN) => BusError::TxQueueFull,
        Some(errno) => BusError::Io { errno },
        None if e.kind() == io::ErrorKind::WouldBlock => BusError::TxQueueFull,
        None => BusError::Io { errno: libc::EIO },
    }
}

impl SocketCanBus {
    /// Open `ifname` receiving every frame (the emulator's view).
    pub fn open(ifname: &str) -> Result<Self, BusError> {
        Self::open_with_filters(ifname, &[(0, 0)])
    }

    /// Open `ifname` receiving only frames of the given nodes: one filter `(n, 0x7F)` per
    /// node matches every COB-ID whose node part is `n` (EMCY, TPDOs, SDO responses,
    /// heartbeats), and nothing of NMT or SYNC. The master's view.
    pub fn open_for_nodes(ifname: &str, node_ids: &[u8]) -> Result<Self, BusError> {
        let filters: Vec<(u32, u32)> = node_ids.iter().map(|&n| (u32::from(n), 0x7F)).collect();
        Self::open_with_filters(ifname, &filters)
    }

    /// Open `ifname` with `(id, mask)` receive filters (`socketcan::CanFilter`
    /// semantics), error frames of [`ERROR_MASK`] enabled, non-blocking.
    pub fn open_with_filters(ifname: &str, filters: &[(u32, u32)]) -> Result<Self, BusError> {
        let sock = CanSocket::open(ifname).map_err(|e| io_error(&e))?;
        sock.set_nonblocking(true).map_err(|e| io_error(&e))?;
        sock.set_filters(filters).map_err(|e| io_error(&e))?;
        sock.set_error_filter(ERROR_MASK)
            .map_err(|e| io_error(&e))?;
        Ok(Self {
            sock,
            extended: 0,
            remote: 0,
        })
    }

    /// Wait until the socket is readable or `d` has passed. `Ok(false)` on timeout.
    fn wait_readable(&self, d: Duration) -> Result<bool, BusError> {
        let mut pfd = libc::pollfd {
            fd: self.sock.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            // Capped so that it fits every `time_t` (32-bit on some targets).
            tv_sec: d.as_secs().min(i32::MAX as u64) as _,
            tv_nsec: d.subsec_nanos() as libc::c_long,
        };
        // SAFETY: `pfd` and `ts` are valid for the duration of the call, the count is 1,
        // and a null signal mask means "do not change the mask".
        let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        match r {
            0 => Ok(false),
            r if r > 0 => Ok(true),
            _ => {
                let e = io::Error::last_os_error();
                if e.raw_os_error() == Some(libc::EINTR) {
                    Ok(true)
                } else {
                    Err(io_error(&e))
                }
            }
        }
    }
}

impl CanBus for SocketCanBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        let (Some(id), payload) = (StandardId::new(f.id), f.payload()) else {
            return Err(BusError::Io {
                errno: libc::EINVAL,
            });
        };
        let Some(frame) = CanDataFrame::new(id, payload) else {
            return Err(BusError::Io {
                errno: libc::EINVAL,
            });
        };
        self.sock.write_frame(&frame).map_err(|e| io_error(&e))
    }

    fn ignored_frames(&self) -> (u64, u64) {
        (self.extended, self.remote)
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, BusError> {
        let start = Instant::now();
        loop {
            match self.sock.read_frame() {
                Ok(SockFrame::Data(d)) if !d.is_extended() => {
                    let id = match d.id() {
                        socketcan::Id::Standard(s) => s.as_raw(),
                        socketcan::Id::Extended(_) => 0,
                    };
                    let data = d.data();
                    let mut buf = [0u8; 8];
                    let n = data.len().min(8);
                    buf[..n].copy_from_slice(&data[..n]);
                    return Ok(Some(CanFrame::from_parts(id, n, buf)));
                }
                Ok(SockFrame::Data(_)) => self.extended += 1,
                Ok(SockFrame::Remote(_)) => self.remote += 1,
                Ok(SockFrame::Error(e)) => {
                    let mut buf = [0u8; 8];
                    let data = e.data();
                    let n = data.len().min(8);
                    buf[..n].copy_from_slice(&data[..n]);
                    return Err(BusError::from_error_frame(e.error_bits(), buf));
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    let elapsed = start.elapsed();
                    if elapsed >= timeout {
                        return Ok(None);
                    }
                    if !self.wait_readable(timeout - elapsed)? {
                        return Ok(None);
                    }
                    continue;
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => return Err(io_error(&e)),
            }
            if start.elapsed() >= timeout {
                return Ok(None);
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::Drive;
    use crate::can::master::tests::DoubleIntegrator;
    use crate::can::{CanBusConfig, CanMaster, Emulator, EmulatorConfig};
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    #[test]
    fn open_missing_interface_is_an_error() {
        let e = SocketCanBus::open("dualv-nonexist").unwrap_err();
        assert!(matches!(e, BusError::Io { .. }), "{e:?}");
    }

    /// Master and emulator on two sockets of a real vcan interface. Needs
    /// `DUALV_VCAN_IFACE` (see scripts/vcan-tests.sh); skipped otherwise.
    #[test]
    #[ignore = "needs a vcan interface in DUALV_VCAN_IFACE"]
    fn master_and_emulator_over_vcan() {
        let Ok(iface) = std::env::var("DUALV_VCAN_IFACE") else {
            eprintln!("DUALV_VCAN_IFACE not set: skipped");
            return;
        };
        let mut cfg = CanBusConfig::dual_v_default();
        cfg.interface = iface.clone();
        cfg.sync_timeout = Duration::from_millis(20);
        let mut emu_bus = SocketCanBus::open(&iface).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let stop2 = stop.clone();
        let ecfg = EmulatorConfig::from(&cfg);
        let emu = std::thread::spawn(move || {
            let mut e = Emulator::new(ecfg, DoubleIntegrator::new(0.002));
            e.run(&mut emu_bus, &stop2).unwrap()
        });
        let bus = SocketCanBus::open_for_nodes(&iface, &cfg.node_ids).unwrap();
        let mut m = CanMaster::new(bus, cfg).unwrap();
        m.enable().unwrap();
        let mut fb = m.read().unwrap();
        for _ in 0..200 {
            m.write(&[0.5, -0.5, 0.25, -0.25]).unwrap();
            fb = m.read().unwrap();
        }
        assert!(
            fb.position_rad[0] > 0.0 && fb.position_rad[1] < 0.0,
            "{fb:?}"
        );
        let c = m.counters();
        assert_eq!(c.foreign + c.tpdo_malformed + c.emcy_received, 0, "{c:?}");
        m.disable().unwrap();
        stop.store(true, Ordering::Relaxed);
        let stats = emu.join().unwrap();
        assert!(stats.syncs >= 200, "{stats}");
    }
}
