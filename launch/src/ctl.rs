//! `deftgrip ctl COMMAND`: the operator's commands for a running graph, answered by its
//! supervisor over the iceoryx2 request-response service `supervisor/ctl` — accepted, or
//! refused with the reason. The supervisor writes every command and its answer into the run's
//! `events.jsonl`; `docs/security.md` says who may send what.

use std::time::{Duration, Instant};

use anyhow::{Result, anyhow, bail};
use clap::{Args, ValueEnum};
use runtime::Node;
use runtime::graph::Graph;
use shm_types::{CtlCommand, CtlReply, CtlRequest, service};

/// What `deftgrip ctl` asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Verb {
    /// The supervisor's view: processes, safe state and its causes.
    Status,
    /// HOLD at the current grip and freeze the arm, until `resume`.
    Pause,
    /// Leave the pause, or the grasp's SafeHold once the fault that caused it is over
    /// (refused, with the causes, while it is not); after `place`, start picking again.
    Resume,
    /// Finish the pick in progress by placing what is held, then wait for `resume`.
    Place,
    /// Finish the pick in progress by placing what is held, then end the job.
    Stop,
    /// Turn the hand's torque off (what it holds can fall); needs --confirm.
    ReleasePower,
}

impl Verb {
    fn command(self) -> CtlCommand {
        match self {
            Verb::Status => CtlCommand::Status,
            Verb::Pause => CtlCommand::Pause,
            Verb::Resume => CtlCommand::Resume,
            Verb::Place => CtlCommand::Place,
            Verb::Stop => CtlCommand::Stop,
            Verb::ReleasePower => CtlCommand::ReleasePower,
        }
    }
}

/// `deftgrip ctl`.
#[derive(Debug, Args)]
pub struct CtlArgs {
    /// The command.
    #[arg(value_enum)]
    pub verb: Verb,
    /// Graph file of the running graph (for its prefix).
    #[arg(long, default_value = "launch/graphs/sim-cell.toml")]
    pub graph: std::path::PathBuf,
    /// The running graph's prefix, instead of the graph file's.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Confirm `release-power`.
    #[arg(long)]
    pub confirm: bool,
    /// Give up waiting for the answer after this many seconds.
    #[arg(long, default_value_t = 5.0)]
    pub timeout_s: f64,
}

/// The supervisor's answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Answer {
    /// Accepted (done or under way).
    pub accepted: bool,
    /// What was done, or why not.
    pub text: String,
}

/// Sends `verb` to the supervisor of the graph with `prefix` and waits for its answer.
pub fn send(prefix: &str, verb: Verb, confirm: bool, timeout: Duration) -> Result<Answer> {
    let node = Node::open(prefix, "deftgrip-ctl", 997)?;
    let name = service::ctl_name(prefix);
    let service_name = node.ctl_service_name()?;
    let service = node
        .iceoryx()
        .service_builder(&service_name)
        .request_response::<CtlRequest, CtlReply>()
        .open()
        .map_err(|e| {
            anyhow!(
                "no supervisor answers for graph prefix \"{prefix}\" ({e:?}): is the graph running, as this user? (`deftgrip run` starts it; --prefix or --graph say which one)"
            )
        })?;
    let client = service
        .client_builder()
        .create()
        .map_err(|e| anyhow!("connecting to {name}: {e:?}"))?;
    let id = u64::from(std::process::id()) << 16 | 1;
    let request = CtlRequest {
        command: verb.command().code(),
        confirm: u32::from(confirm),
        id,
    };
    let pending = client
        .send_copy(request)
        .map_err(|e| anyhow!("sending the request: {e:?}"))?;
    let until = Instant::now() + timeout;
    while Instant::now() < until {
        if let Some(reply) = pending
            .receive()
            .map_err(|e| anyhow!("receiving the answer: {e:?}"))?
        {
            let r = *reply.payload();
            return Ok(Answer {
                accepted: r.accepted == 1,
                text: r.text().to_string(),
            });
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    bail!(
        "the supervisor of \"{prefix}\" did not answer within {:.1} s",
        timeout.as_secs_f64()
    )
}

/// `deftgrip ctl`: prints the answer; exit status 0 accepted, 1 refused, 2 no answer.
pub fn command(args: &CtlArgs) -> Result<std::process::ExitCode> {
    let prefix = match &args.prefix {
        Some(p) => p.clone(),
        None => Graph::load(&args.graph)?.prefix,
    };
    let answer = send(
        &prefix,
        args.verb,
        args.confirm,
        Duration::from_secs_f64(args.timeout_s.max(0.1)),
    );
    match answer {
        Ok(a) => {
            let verb = args
                .verb
                .to_possible_value()
                .map_or_else(String::new, |v| v.get_name().to_string());
            println!(
                "{verb}: {}: {}",
                if a.accepted { "accepted" } else { "refused" },
                a.text
            );
            Ok(std::process::ExitCode::from(if a.accepted { 0 } else { 1 }))
        }
        Err(e) => {
            eprintln!("deftgrip ctl: {e:#}");
            Ok(std::process::ExitCode::from(2))
        }
    }
}
