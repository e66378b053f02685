//! The supervisor's end of `deftgrip ctl`: an iceoryx2 request-response service
//! ([`shm_types::service::CTL`]) under the graph's prefix. Every request is handed to the
//! [`crate::Supervisor`] as an [`Observation::Ctl`] and answered with its
//! [`crate::Action::CtlReply`].
//!
//! **Who may send.** The service lives in the graph's per-user iceoryx2 root, so only the
//! user the cell runs as can open it at all; of that user's processes, only the `deftgrip`
//! command (the binary beside the process binaries, checked through `/proc/<pid>/exe` of the
//! client's node) is answered — and the graph's zenoh bridge (`deftgrip-bridge` beside them)
//! when its `remote_ctl` is on: it relays the commands a station signed with the cell's key.
//! Any other client is refused and reported as a security event.

use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};
use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::request_response::PortFactory as RrFactory;
use runtime::node::{Ipc, Node};
use shm_types::{CtlReply, CtlRequest, service};

use crate::Observation;

type Active = ActiveRequest<Ipc, CtlRequest, (), CtlReply, ()>;

/// The server and the requests waiting for their answer.
pub struct CtlServer {
    service: RrFactory<Ipc, CtlRequest, (), CtlReply, ()>,
    server: Server<Ipc, CtlRequest, (), CtlReply, ()>,
    pending: Vec<(u64, Active)>,
    next_id: u64,
    /// The executables answered: `deftgrip`, and the bridge when it relays.
    allowed: Vec<PathBuf>,
}

impl std::fmt::Debug for CtlServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CtlServer")
            .field("pending", &self.pending.len())
            .field("allowed", &self.allowed)
            .finish_non_exhaustive()
    }
}

impl CtlServer {
    /// Creates the service of `node`'s graph, answering clients that run one of `allowed`
    /// (the `deftgrip` command's executable first).
    pub fn open(node: &Node, allowed: &[&Path]) -> Result<Self> {
        let name = service::ctl_name(node.prefix());
        let service_name = node.ctl_service_name()?;
        // A supervisor killed while it created the service leaves it unfinished; the next one
        // removes it and creates it again, as every graph service.
        let service = runtime::port::open_retrying(node, &name, || {
            node.iceoryx()
                .service_builder(&service_name)
                .request_response::<CtlRequest, CtlReply>()
                .max_servers(1)
                .max_clients(4)
                .open_or_create()
        })
        .map_err(|e| anyhow!("creating {name}: {e:?}"))?;
        let server = service
            .server_builder()
            .create()
            .map_err(|e| anyhow!("serving {name}: {e:?}"))?;
        Ok(CtlServer {
            service,
            server,
            pending: Vec::new(),
            next_id: 1,
            allowed: allowed
                .iter()
                .map(|p| p.canonicalize().unwrap_or_else(|_| p.to_path_buf()))
                .collect(),
        })
    }

    /// Takes the requests that arrived into `obs`.
    pub fn drain(&mut self, obs: &mut Vec<Observation>) {
        loop {
            let active = match self.server.receive() {
                Ok(Some(a)) => a,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("ctl: receiving a request failed: {e:?}");
                    break;
                }
            };
            let id = self.next_id;
            self.next_id += 1;
            let request = *active.payload();
            obs.push(Observation::Ctl {
                id,
                command: request.command,
                confirm: request.confirm == 1,
                client: self.check_client(&active),
            });
            self.pending.push((id, active));
        }
    }

    /// `Ok` when the client's node runs one of the allowed executables.
    fn check_client(&self, active: &Active) -> Result<(), String> {
        let origin = active.origin();
        let mut node_id = None;
        self.service.dynamic_config().list_clients(|c| {
            if c.client_id == origin {
                node_id = Some(c.node_id);
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        let node_id = node_id.ok_or_else(|| "a client the service does not list".to_string())?;
        let pid = node_id
            .pid::<Ipc>()
            .map(|p| p.value() as u32)
            .map_err(|_| "a client whose process is unknown".to_string())?;
        let exe = std::fs::read_link(format!("/proc/{pid}/exe"))
            .map_err(|e| format!("pid {pid}, whose executable cannot be read ({e})"))?;
        if self.allowed.contains(&exe) {
            Ok(())
        } else {
            Err(format!(
                "pid {pid} running {} (not {})",
                exe.display(),
                self.allowed
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" or ")
            ))
        }
    }

    /// Sends the answer to request `id`.
    pub fn reply(&mut self, id: u64, accepted: bool, text: &str) {
        let Some(i) = self.pending.iter().position(|(p, _)| *p == id) else {
            return;
        };
        let (_, active) = self.pending.swap_remove(i);
        if let Err(e) = active.send_copy(CtlReply::new(id, accepted, text)) {
            tracing::warn!("ctl: the answer to request {id} was not sent: {e:?}");
        }
    }
}
