//! A simulator worker process: spawned with its protocol on stdin/stdout, read by a
//! thread of its own so every call has a timeout, and killed when it overruns, dies,
//! raises an exception or answers nonsense. A dead worker is replaced on the next
//! call.

use crate::protocol::{FrameError, Message};
use serde_json::Value;
use std::io::{BufReader, BufWriter};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Duration;

/// How to start a worker: the interpreter, the script and its environment.
#[derive(Debug, Clone)]
pub struct WorkerSpec {
    /// Program to run (a Python interpreter).
    pub program: PathBuf,
    /// Its arguments (the worker script).
    pub args: Vec<String>,
    /// Extra environment variables.
    pub env: Vec<(String, String)>,
    /// What to call it in messages (`libero`, `pointmass`).
    pub label: String,
}

/// Why a call to a worker failed.
#[derive(Debug, Clone, thiserror::Error)]
pub enum WorkerError {
    /// The process could not be started.
    #[error("could not start the {label} worker `{program}`: {source}")]
    Spawn {
        /// The worker's label in messages, e.g. `libero`.
        label: String,
        /// The interpreter that was run, as a path.
        program: String,
        /// The OS error (shared: the error is `Clone`, `io::Error` is not).
        source: std::sync::Arc<std::io::Error>,
    },
    /// The worker did not answer in time; it was killed.
    #[error("the {label} worker did not answer `{op}` within {seconds:.1} s (killed)")]
    Timeout {
        /// The worker's label in messages, e.g. `libero`.
        label: String,
        /// The request's `op`, e.g. `step`.
        op: String,
        /// The time limit it ran past, in seconds.
        seconds: f64,
    },
    /// The worker exited or closed its output.
    #[error("the {label} worker died during `{op}` ({status})")]
    Died {
        /// The worker's label in messages, e.g. `libero`.
        label: String,
        /// The request's `op`, e.g. `step`.
        op: String,
        /// Its exit status, as far as known.
        status: String,
    },
    /// The worker's reply was not a message; it was killed.
    #[error("the {label} worker sent a malformed reply to `{op}`: {reason} (killed)")]
    Malformed {
        /// The worker's label in messages, e.g. `libero`.
        label: String,
        /// The request's `op`, e.g. `step`.
        op: String,
        /// What was wrong.
        reason: String,
    },
    /// The worker raised an exception serving the request (its `internal`
    /// refusal); it was killed, since its simulator state cannot be trusted.
    #[error("the {label} worker raised an exception during `{op}`: {message} (killed)")]
    Exception {
        /// The worker's label in messages, e.g. `libero`.
        label: String,
        /// The request's `op`, e.g. `step`.
        op: String,
        /// The exception, as the worker reported it.
        message: String,
    },
    /// The worker refused the request (it lives on).
    #[error("{message}")]
    Refused {
        /// The worker's error kind, e.g. `unknown_task`, `init_state_out_of_range`.
        kind: String,
        /// The worker's explanation, shown as the error's whole message.
        message: String,
    },
}

impl WorkerError {
    /// Whether the worker process is gone (and the next call starts a new one).
    pub fn is_fatal(&self) -> bool {
        !matches!(self, WorkerError::Refused { .. })
    }
}

struct Live {
    child: Child,
    stdin: BufWriter<ChildStdin>,
    replies: Receiver<Result<Message, FrameError>>,
}

/// A worker process that is (re)started on demand.
pub struct Worker {
    spec: WorkerSpec,
    live: Option<Live>,
    failures: usize,
}

impl Worker {
    /// A worker that starts on its first call.
    pub fn new(spec: WorkerSpec) -> Self {
        Worker {
            spec,
            live: None,
            failures: 0,
        }
    }

    /// How many calls killed the worker (timeouts, deaths, malformed replies).
    pub fn failures(&self) -> usize {
        self.failures
    }

    /// The process id of the running worker, if one runs.
    pub fn pid(&self) -> Option<u32> {
        self.live.as_ref().map(|l| l.child.id())
    }

    fn start(&mut self) -> Result<&mut Live, WorkerError> {
        if self.live.is_none() {
            let mut cmd = Command::new(&self.spec.program);
            cmd.args(&self.spec.args)
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::inherit());
            for (k, v) in &self.spec.env {
                cmd.env(k, v);
            }
            let mut child = cmd.spawn().map_err(|e| WorkerError::Spawn {
                label: self.spec.label.clone(),
                program: self.spec.program.display().to_string(),
                source: std::sync::Arc::new(e),
            })?;
            let stdin = BufWriter::new(child.stdin.take().expect("piped stdin"));
            let mut stdout = BufReader::new(child.stdout.take().expect("piped stdout"));
            let (tx, replies) = mpsc::channel();
            std::thread::spawn(move || loop {
                let msg = Message::read_from(&mut stdout);
                let stop = msg.is_err();
                if tx.send(msg).is_err() || stop {
                    return;
                }
            });
            self.live = Some(Live {
                child,
                stdin,
                replies,
            });
        }
        Ok(self.live.as_mut().expect("just started"))
    }

    /// Sends `request` and waits up to `timeout` for the reply. A refusal
    /// (`ok: false`) is [`WorkerError::Refused`]; an exception in the worker
    /// ([`WorkerError::Exception`]), a timeout, a death or a malformed reply kills
    /// the process, and the next call starts a fresh one.
    pub fn call(&mut self, request: &Message, timeout: Duration) -> Result<Message, WorkerError> {
        let op = request
            .header
            .get("op")
            .and_then(Value::as_str)
            .unwrap_or("?")
            .to_string();
        let label = self.spec.label.clone();
        let live = self.start()?;
        let sent = request.write_to(&mut live.stdin);
        let reply = match sent {
            Ok(()) => live.replies.recv_timeout(timeout),
            Err(_) => Err(RecvTimeoutError::Disconnected),
        };
        if !matches!(reply, Ok(Ok(_))) {
            self.failures += 1;
        }
        match reply {
            Ok(Ok(msg)) => {
                let answer = answer(msg, &label, &op);
                if matches!(&answer, Err(e) if e.is_fatal()) {
                    self.failures += 1;
                    self.kill();
                }
                answer
            }
            Ok(Err(FrameError::Malformed(reason))) => {
                self.kill();
                Err(WorkerError::Malformed { label, op, reason })
            }
            Err(RecvTimeoutError::Timeout) => {
                self.kill();
                Err(WorkerError::Timeout {
                    label,
                    op,
                    seconds: timeout.as_secs_f64(),
                })
            }
            Ok(Err(_)) | Err(RecvTimeoutError::Disconnected) => {
                let status = self.kill();
                Err(WorkerError::Died { label, op, status })
            }
        }
    }

    /// Kills a worker whose (well-framed) reply could not be trusted, counting it
    /// as a failure; the next call starts a fresh one.
    pub fn discard(&mut self) {
        if self.live.is_some() {
            self.failures += 1;
            self.kill();
        }
    }

    /// Kills the worker (if one runs) and reports how it ended.
    pub fn kill(&mut self) -> String {
        let Some(mut live) = self.live.take() else {
            return "not running".into();
        };
        let _ = live.child.kill();
        match live.child.wait() {
            Ok(status) => status.to_string(),
            Err(e) => format!("wait failed: {e}"),
        }
    }

    /// Asks the worker to exit, then makes sure it has.
    pub fn close(&mut self) {
        if self.live.is_some() {
            let bye = Message::new(serde_json::json!({"op": "close"}));
            let _ = self.call(&bye, Duration::from_secs(5));
            if let Some(mut live) = self.live.take() {
                let _ = live.child.kill();
                let _ = live.child.wait();
            }
        }
    }
}

impl Drop for Worker {
    fn drop(&mut self) {
        self.close();
    }
}

/// The `kind` of a refusal that reports an exception raised in the worker.
pub const INTERNAL_KIND: &str = "internal";

/// A well-framed reply to `op` as a result: `ok: true` is the message; an
/// `internal` refusal is [`WorkerError::Exception`] (the caller kills the
/// worker); any other refusal is [`WorkerError::Refused`].
fn answer(msg: Message, label: &str, op: &str) -> Result<Message, WorkerError> {
    match refusal(msg) {
        Err(WorkerError::Refused { kind, message }) if kind == INTERNAL_KIND => {
            Err(WorkerError::Exception {
                label: label.into(),
                op: op.into(),
                message,
            })
        }
        other => other,
    }
}

fn refusal(msg: Message) -> Result<Message, WorkerError> {
    if msg.header.get("ok").and_then(Value::as_bool) == Some(true) {
        return Ok(msg);
    }
    let text = |k: &str| {
        msg.header
            .get(k)
            .and_then(Value::as_str)
            .unwrap_or("")
            .to_string()
    };
    Err(WorkerError::Refused {
        kind: text("kind"),
        message: text("error"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn refused(kind: &str) -> Message {
        Message::new(
            json!({"ok": false, "kind": kind, "error": "ZeroDivisionError: division by zero"}),
        )
    }

    #[test]
    fn an_exception_in_the_worker_is_fatal_and_names_the_request() {
        let err = answer(refused("internal"), "pointmass", "step").unwrap_err();
        assert!(matches!(err, WorkerError::Exception { .. }), "{err:?}");
        assert!(err.is_fatal());
        assert_eq!(
            err.to_string(),
            "the pointmass worker raised an exception during `step`: ZeroDivisionError: division by zero (killed)"
        );
    }

    #[test]
    fn other_refusals_leave_the_worker_alive() {
        for kind in ["unknown_task", "init_state_out_of_range", "bad_request", ""] {
            let err = answer(refused(kind), "pointmass", "reset").unwrap_err();
            assert!(
                matches!(&err, WorkerError::Refused { kind: k, .. } if k == kind),
                "{err:?}"
            );
            assert!(!err.is_fatal(), "{kind}");
        }
        let ok = Message::new(json!({"ok": true}));
        assert!(answer(ok, "pointmass", "step").is_ok());
    }
}
