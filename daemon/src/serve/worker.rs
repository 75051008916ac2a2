//! The command worker: one thread that validates and queues every command the socket
//! thread does not answer itself (enable, disable, hold, move-to, run, fault-reset, runs).
//!
//! Jobs arrive through a bounded channel ([`WORKER_QUEUE`] places): the socket thread
//! never waits for the worker, it answers `unavailable` when the channel is full. A job
//! carries a cancel mark the socket thread sets when its client hangs up;
//! [`CommandSide::handle_job`] looks at it after validation, right before anything is
//! created or queued, and drops the command (logged once). Replies go back through an
//! unbounded channel (at most [`WORKER_QUEUE`] + 1 in flight) and a byte on the wake
//! socket, so the socket thread's `poll` returns.

use std::io::Write;
use std::os::unix::net::UnixStream;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, Sender};

use serde_json::Value;

use super::commands::{CommandSide, JobCtx};
use super::protocol::{ErrorKind, Request, error_reply, ok_reply};
use super::stopline::StopStamp;

/// Jobs that may wait for the worker (beyond the one it is working on).
pub const WORKER_QUEUE: usize = 4;

/// Which connection a job belongs to (its slot and the slot's generation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin {
    pub slot: usize,
    pub generation: u64,
}

/// One request for the worker.
#[derive(Debug)]
pub struct Job {
    pub origin: Origin,
    pub request: Request,
    pub id: Value,
    /// The stop requests made before the request line was complete.
    pub stamp: StopStamp,
    /// Set when the client has gone.
    pub cancelled: Arc<AtomicBool>,
}

/// The reply of a job.
#[derive(Debug)]
pub struct Done {
    pub origin: Origin,
    pub reply: Value,
}

/// The worker's loop: until the job channel closes (the socket thread ended).
pub fn run(side: Arc<CommandSide>, jobs: Receiver<Job>, done: Sender<Done>, wake: UnixStream) {
    for job in jobs {
        let name = job.request.name();
        if job.cancelled.load(Ordering::Acquire) {
            // Its client left before it was handed over: not even validated.
            tracing::warn!("dropped `{name}`: its client disconnected before it was queued");
            continue;
        }
        let ctx = JobCtx {
            stamp: job.stamp,
            cancelled: Some(&job.cancelled),
        };
        let reply = match side.handle_job(&job.request, &ctx) {
            Ok(fields) => ok_reply(name, &job.id, fields),
            Err((kind, message)) => {
                if job.cancelled.load(Ordering::Acquire) && message == JobCtx::DROPPED {
                    tracing::warn!(
                        "dropped `{name}`: its client disconnected before it was queued"
                    );
                } else if kind == ErrorKind::Refused {
                    tracing::warn!("refused `{name}`: {message}");
                }
                error_reply(name, &job.id, kind, &message)
            }
        };
        if done
            .send(Done {
                origin: job.origin,
                reply,
            })
            .is_err()
        {
            return;
        }
        // Full: a wake-up is pending already.
        let _ = (&wake).write(&[1]);
    }
}
