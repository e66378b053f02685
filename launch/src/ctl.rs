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
    /// Send the command from a station, through the cell's zenoh bridge: the router (or
    /// listening bridge) to reach, e.g. tcp/10.0.0.5:7447. Needs --cell, and the cell's key
    /// (--key-file) unless the command is meant to be refused.
    #[arg(long)]
    pub zenoh: Option<String>,
    /// The cell (its bridge's `cell`, default its graph's name) for --zenoh.
    #[arg(long)]
    pub cell: Option<String>,
    /// The cell's command key: a file of the station, readable by its owner only (mode 0600),
    /// whose first line is the key the cell's bridge has (params.ctl_key_file).
    #[arg(long)]
    pub key_file: Option<std::path::PathBuf>,
}

/// Sends `verb` to `cell` through its zenoh bridge at `endpoint`, signed with `key` (unsigned
/// without one: the bridge refuses it, and logs that it did).
pub fn send_remote(
    endpoint: &str,
    cell: &str,
    key: Option<&[u8]>,
    verb: &str,
    confirm: bool,
    timeout: Duration,
) -> Result<bridge::auth::Reply> {
    use bridge::{auth, keys, wire};
    use zenoh::Wait;
    keys::check_cell(cell).map_err(|e| anyhow::anyhow!("--cell: {e}"))?;
    let config = bridge::session::station(endpoint).map_err(|e| anyhow::anyhow!("--zenoh: {e}"))?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot reach zenoh at {endpoint}: {e}"))?;
    let request = match key {
        Some(k) => auth::sign(k, cell, verb, confirm, auth::wall_ms()),
        None => auth::Request {
            verb: verb.to_string(),
            confirm,
            ts_ms: auth::wall_ms(),
            nonce: auth::nonce(),
            mac: String::new(),
        },
    };
    let key_expr = keys::ctl(cell);
    let replies = session
        .get(&key_expr)
        .payload(serde_json::to_vec(&request)?)
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow::anyhow!("asking {key_expr}: {e}"))?;
    // The first answer counts (one bridge serves a cell's key).
    let answer = match replies.recv() {
        Ok(reply) => match reply.result() {
            Ok(sample) => {
                let bytes = sample.payload().to_bytes();
                Some(
                    wire::read_json::<auth::Reply>(&bytes, auth::MAX_REQUEST_BYTES * 4)
                        .map_err(|e| anyhow::anyhow!("{key_expr}: unreadable answer: {e}"))?,
                )
            }
            Err(e) => {
                let bytes = e.payload().to_bytes();
                anyhow::bail!("{key_expr}: {}", String::from_utf8_lossy(&bytes));
            }
        },
        Err(_) => None,
    };
    let _ = session.close().wait();
    answer.ok_or_else(|| {
        anyhow::anyhow!(
            "no bridge of cell \"{cell}\" answered on {endpoint} within {:.1} s (is the cell's bridge running and linked to it?)",
            timeout.as_secs_f64()
        )
    })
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
    let verb = args
        .verb
        .to_possible_value()
        .map_or_else(String::new, |v| v.get_name().to_string());
    if let Some(endpoint) = &args.zenoh {
        let Some(cell) = &args.cell else {
            anyhow::bail!("--zenoh needs --cell NAME: the cell to command");
        };
        let key = args
            .key_file
            .as_deref()
            .map(bridge::auth::read_key_file)
            .transpose()
            .map_err(|e| anyhow::anyhow!("--key-file: {e}"))?;
        let timeout = Duration::from_secs_f64(args.timeout_s.max(0.1));
        return match send_remote(endpoint, cell, key.as_deref(), &verb, args.confirm, timeout) {
            Ok(r) => {
                println!(
                    "{verb} (cell \"{cell}\"): {} by the {}: {}",
                    if r.accepted { "accepted" } else { "refused" },
                    r.by,
                    r.text
                );
                Ok(std::process::ExitCode::from(if r.accepted { 0 } else { 1 }))
            }
            Err(e) => {
                eprintln!("deftgrip ctl: {e:#}");
                Ok(std::process::ExitCode::from(2))
            }
        };
    }
    if args.cell.is_some() || args.key_file.is_some() {
        anyhow::bail!(
            "--cell and --key-file go with --zenoh (a command through the cell's bridge)"
        );
    }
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
