//! The client side of the supervisor's request-response service `supervisor/ctl`: one operator
//! command, sent and answered. `deftgrip ctl` uses it on the robot PC; the zenoh bridge uses it
//! for authenticated remote commands.

use std::time::{Duration, Instant};

use shm_types::{CtlCommand, CtlReply, CtlRequest, service};

use crate::{Node, RuntimeError};

/// The supervisor's answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    /// Accepted (done or under way).
    pub accepted: bool,
    /// What was done, or why not.
    pub text: String,
}

/// Why a command got no answer.
#[derive(Debug, thiserror::Error)]
pub enum CtlError {
    /// No supervisor serves `supervisor/ctl` under the prefix.
    #[error(
        "no supervisor answers for graph prefix \"{prefix}\" ({detail}): is the graph running, as this user?"
    )]
    NoSupervisor {
        /// The graph prefix.
        prefix: String,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The request could not be sent or its answer read.
    #[error("{what}: {detail}")]
    Transport {
        /// What failed.
        what: &'static str,
        /// iceoryx2's reason.
        detail: String,
    },
    /// The supervisor did not answer in time.
    #[error("the supervisor of \"{prefix}\" did not answer within {:.1} s", timeout.as_secs_f64())]
    Timeout {
        /// The graph prefix.
        prefix: String,
        /// How long the client waited.
        timeout: Duration,
    },
    /// The node could not be opened.
    #[error("{0}")]
    Runtime(#[from] RuntimeError),
}

/// Sends `command` through `node` to the supervisor of its graph and waits up to `timeout` for
/// the answer. `id` is echoed in the reply; pick one no other client of the graph uses at the
/// same moment (the pid in the high bits does).
pub fn send(
    node: &Node,
    command: CtlCommand,
    confirm: bool,
    id: u64,
    timeout: Duration,
) -> Result<Answer, CtlError> {
    let prefix = node.prefix().to_string();
    let service_name = node.ctl_service_name().map_err(RuntimeError::from)?;
    let service = node
        .iceoryx()
        .service_builder(&service_name)
        .request_response::<CtlRequest, CtlReply>()
        .open()
        .map_err(|e| CtlError::NoSupervisor {
            prefix: prefix.clone(),
            detail: format!("{e:?}"),
        })?;
    let client = service
        .client_builder()
        .create()
        .map_err(|e| CtlError::Transport {
            what: "connecting to supervisor/ctl",
            detail: format!("{e:?} ({})", service::ctl_name(&prefix)),
        })?;
    let request = CtlRequest {
        command: command.code(),
        confirm: u32::from(confirm),
        id,
    };
    let pending = client.send_copy(request).map_err(|e| CtlError::Transport {
        what: "sending the request",
        detail: format!("{e:?}"),
    })?;
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if let Some(reply) = pending.receive().map_err(|e| CtlError::Transport {
            what: "receiving the answer",
            detail: format!("{e:?}"),
        })? {
            let r = *reply.payload();
            return Ok(Answer {
                accepted: r.accepted == 1,
                text: r.text().to_string(),
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Err(CtlError::Timeout { prefix, timeout })
}
