//! `deftgrip ctl COMMAND`: the operator's commands for a running graph, answered by its
//! supervisor over the iceoryx2 request-response service `supervisor/ctl` — accepted, or
//! refused with the reason. The supervisor writes every command and its answer into the run's
//! `events.jsonl`; `docs/security.md` says who may send what.

use std::time::Duration;

use anyhow::Result;
use clap::{Args, ValueEnum};
use runtime::Node;
pub use runtime::ctl::Answer;
use runtime::graph::Graph;
use shm_types::CtlCommand;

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
    /// The supervisor's command.
    pub fn command(self) -> CtlCommand {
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

/// Sends `verb` to the supervisor of the graph with `prefix` and waits for its answer.
pub fn send(prefix: &str, verb: Verb, confirm: bool, timeout: Duration) -> Result<Answer> {
    let node = Node::open(prefix, "deftgrip-ctl", 997)?;
    let id = u64::from(std::process::id()) << 16 | 1;
    Ok(runtime::ctl::send(
        &node,
        verb.command(),
        confirm,
        id,
        timeout,
    )?)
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
