//! The start of every process's `main`: common arguments, logging, the graph file, the node,
//! realtime requests. A process's `main.rs` is wiring only:
//!
//! ```ignore
//! fn main() -> std::process::ExitCode {
//!     runtime::process::main("slip", |ctx| { /* open ports, run the loop */ Ok(()) })
//! }
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;

use crate::RuntimeError;
use crate::graph::{Graph, ProcessSpec};
use crate::node::Node;
use crate::rt::{self, RtGrant, RtRequest};

/// Arguments every process binary takes.
#[derive(Debug, Clone, Parser)]
pub struct ProcessArgs {
    /// The graph file.
    #[arg(long)]
    pub graph: PathBuf,
    /// This process's name in the graph.
    #[arg(long)]
    pub process: String,
}

/// What a process gets to run with.
#[derive(Debug)]
pub struct ProcessCtx {
    /// The validated graph.
    pub graph: Graph,
    /// Its own entry.
    pub spec: ProcessSpec,
    /// Its node, under the graph's prefix.
    pub node: Node,
    /// What the OS granted of the realtime requests.
    pub grant: RtGrant,
}

impl ProcessCtx {
    /// Parses the `[process.params]` table.
    pub fn params<T: serde::de::DeserializeOwned>(&self) -> Result<T, RuntimeError> {
        self.graph.params(&self.spec).map_err(RuntimeError::Config)
    }

    /// Parses and checks the `[process.params]` table ([`Graph::checked_params`]).
    pub fn checked_params<T: serde::de::DeserializeOwned + crate::graph::Validate>(
        &self,
    ) -> Result<T, RuntimeError> {
        self.graph
            .checked_params(&self.spec)
            .map_err(RuntimeError::Config)
    }

    /// Opens the context from explicit arguments (used by `main` and by in-process tests).
    pub fn open(args: &ProcessArgs, kind: &str) -> Result<Self, RuntimeError> {
        let graph = Graph::load(&args.graph).map_err(RuntimeError::Config)?;
        let (id, spec) = graph
            .process_named(&args.process)
            .map_err(RuntimeError::Config)?;
        if spec.kind != kind {
            return Err(RuntimeError::Spawn(format!(
                "process \"{}\" is of kind \"{}\" in {}, but this binary runs kind \"{kind}\"",
                spec.name,
                spec.kind,
                graph.path.display()
            )));
        }
        let spec = spec.clone();
        crate::cycle::arm_fault_injection()?;
        let node = Node::open(&graph.prefix, &spec.name, id)?;
        let request = RtRequest {
            cpu: spec.cpu,
            priority: spec.priority,
            lock_memory: graph.lock_memory,
        };
        let grant = rt::apply(request, graph.require_rt)?;
        if !grant.refused.is_empty() {
            tracing::warn!(process = %spec.name, "realtime request partly refused: {grant}");
        } else {
            tracing::info!(process = %spec.name, "realtime: {grant}");
        }
        Ok(ProcessCtx {
            graph,
            spec,
            node,
            grant,
        })
    }
}

/// Sets up logging to standard error (`RUST_LOG` filters, default `info`).
pub fn init_logging() {
    init_logging_with("info");
}

/// Sets up logging to standard error: `RUST_LOG` filters, `default` when it is not set.
pub fn init_logging_with(default: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .with_target(false)
        .try_init();
    // iceoryx2 warns when no iceoryx2.toml exists, which is the normal case here.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// Runs a process: parses arguments, opens the context, calls `run`, and turns an error into a
/// message naming the process and a non-zero exit code.
pub fn main(kind: &str, run: impl FnOnce(ProcessCtx) -> Result<(), RuntimeError>) -> ExitCode {
    init_logging();
    let args = ProcessArgs::parse();
    let result = ProcessCtx::open(&args, kind).and_then(run);
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("deftgrip-{kind} ({}): {e}", args.process);
            ExitCode::FAILURE
        }
    }
}
