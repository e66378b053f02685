#![allow(dead_code)] // shared by every fixture binary; each uses a part.

//! What the fault fixtures share: a periodic process that publishes synthetic tactile samples
//! on its first output, with heartbeats from its loop, and lets the fixture decide what each
//! sample (or the process) does wrong: `deftgrip-fixture` by its `fault` param.

use std::path::PathBuf;
use std::process::ExitCode;

use bytemuck::Zeroable;
use clap::Parser;
use runtime::cycle::{Flow, Tick, loop_stats, run_periodic};
use runtime::graph::Graph;
use runtime::liveness::Liveness;
use runtime::process::{ProcessArgs, ProcessCtx};
use runtime::{Output, Release, RuntimeError};
use serde::Deserialize;
use shm_types::{ProcessState, Stamp, TactileSample};

/// `[process.params]` every fixture reads.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Params {
    /// The binary (read by the supervisor).
    #[allow(dead_code)]
    pub binary: String,
    /// Samples to publish before exiting with 0.
    #[serde(default = "default_count")]
    pub count: u64,
    /// Misbehave after this many samples.
    #[serde(default = "default_after")]
    pub after: u64,
    /// When set, misbehave only if this file does not exist yet, and create it: the instance
    /// restarted by the supervisor then behaves.
    #[serde(default)]
    pub once_marker: Option<PathBuf>,
    /// Travels in `board_seq`, as the smoke graph's token.
    #[serde(default)]
    pub token: u32,
    /// What goes wrong once it misbehaves (`deftgrip-fixture`).
    #[serde(default)]
    pub fault: Option<Fault>,
}

/// The faults `deftgrip-fixture` plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fault {
    /// Aborts (SIGABRT).
    Crash,
    /// Its loop hangs: alive, but no heartbeat and no sample any more.
    Hang,
    /// Every other sample carries a NaN force.
    Nan,
    /// Every other sample carries 5000 N, far outside what a tactel reads (finite, correctly
    /// sealed: only a range check sees it).
    Range,
    /// Every other sample claims data captured one second ago (fresh `publish_ns`, old
    /// `origin_ns`): older than any consumer's max age.
    Stale,
    /// Every sample is sent twice with the same sequence number (the second one raw, stamp and
    /// CRC untouched).
    Repeat,
    /// Every other sample claims data captured an hour from now (correctly sealed): never
    /// stale by age, so only the future check sees it.
    Future,
    /// After every sample, a copy whose sequence number is 2^40 ahead (sealed): a forged
    /// stamp that would make every later sample of the real publisher look repeated.
    Jump,
}

fn default_count() -> u64 {
    u64::MAX
}
fn default_after() -> u64 {
    20
}

impl Params {
    /// `true` when this instance is to misbehave (see `once_marker`).
    pub fn misbehave(&self) -> bool {
        match &self.once_marker {
            None => true,
            Some(m) if m.exists() => false,
            Some(m) => std::fs::write(m, b"done").is_ok(),
        }
    }
}

/// What the fixture does with sample number `n` (from 1).
pub enum Send {
    /// Publish it as is (stamped by the port).
    Normal(TactileSample),
    /// Publish it exactly as given, stamp and CRC untouched.
    Raw(TactileSample),
    /// Publish nothing this cycle.
    Nothing,
}

/// A good sample captured at `now_ns`.
pub fn sample(now_ns: u64, token: u32) -> TactileSample {
    let mut s = TactileSample::zeroed();
    s.stamp = Stamp::captured_at(now_ns);
    s.n_tactels = 2;
    s.board_seq = token;
    s.force_n[0] = 1.0;
    s.force_n[1] = 1.1;
    s
}

/// Runs a fixture: `misbehaving` says what to send for sample `n` at `tick` once the fixture
/// misbehaves (`n > after`); before that, good samples are sent.
pub fn main(
    mut behave: impl FnMut(&Params, u64, &Tick, &mut Output<TactileSample>, &mut Liveness) -> Send,
) -> ExitCode {
    runtime::process::init_logging();
    let args = ProcessArgs::parse();
    let kind = match Graph::load(&args.graph)
        .and_then(|g| g.process_named(&args.process).map(|(_, p)| p.kind.clone()))
    {
        Ok(k) => k,
        Err(e) => {
            eprintln!("fixture: {e}");
            return ExitCode::from(2);
        }
    };
    let result = ProcessCtx::open(&args, &kind).and_then(|ctx| {
        let params: Params = ctx.params()?;
        let Release::Periodic(period) = ctx.spec.release else {
            return Err(RuntimeError::Process("a fixture needs a period".into()));
        };
        let topic = *ctx
            .spec
            .outputs
            .first()
            .ok_or_else(|| RuntimeError::Process("a fixture needs an output".into()))?;
        let mut out: Output<TactileSample> = Output::new(&ctx.node, topic)?;
        let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
        let misbehave = params.misbehave();
        let mut stats = loop_stats();
        let mut n = 0u64;
        let mut failure = None;
        run_periodic(period, ctx.spec.deadline, &[], &mut stats, |tick, stats| {
            if let Err(e) = liveness.tick(tick.now_ns, ProcessState::Running, stats, &[]) {
                failure = Some(e);
                return Flow::Stop;
            }
            if out.subscribers() == 0 && n == 0 {
                return Flow::Continue;
            }
            n += 1;
            let what = if misbehave && n > params.after {
                behave(&params, n, &tick, &mut out, &mut liveness)
            } else {
                Send::Normal(sample(tick.now_ns, params.token))
            };
            let sent = match what {
                Send::Normal(s) => out.send(s).map(|_| ()),
                Send::Raw(s) => out.send_raw(s),
                Send::Nothing => Ok(()),
            };
            if let Err(e) = sent {
                failure = Some(e.into());
                return Flow::Stop;
            }
            if n >= params.count {
                Flow::Stop
            } else {
                Flow::Continue
            }
        })?;
        failure.map_or(Ok(()), Err)
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("fixture ({}): {e}", args.process);
            ExitCode::FAILURE
        }
    }
}
