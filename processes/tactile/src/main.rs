//! `deftgrip-tactile`: the periodic sampler wired to iceoryx2. Each release takes the newest
//! reading of its backend (never blocking) and publishes it on `tactile/sample`.

use std::path::Path;
use std::process::ExitCode;

use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::process::ProcessCtx;
use runtime::{Input, Output, Release, RuntimeError, monotonic_ns};
use shm_types::{ProcessState, TactileSample, service};
use tactile::replay::{Player, Recording};
use tactile::serial::SerialReader;
use tactile::{Reading, TactileParams, check_period, from_world};

/// Where readings come from.
enum Backend {
    Sim(Box<Input<TactileSample>>),
    Serial(SerialReader),
    Replay(Player),
}

fn main() -> ExitCode {
    runtime::process::main("tactile", |ctx| run(&ctx))
}

fn setting(ctx: &ProcessCtx, e: impl std::fmt::Display) -> RuntimeError {
    RuntimeError::Other(format!(
        "{}: process \"{}\": {e}",
        ctx.graph.path.display(),
        ctx.spec.name
    ))
}

fn run(ctx: &ProcessCtx) -> Result<(), RuntimeError> {
    let params: TactileParams = ctx.checked_params()?;
    let Release::Periodic(period) = ctx.spec.release else {
        return Err(setting(
            ctx,
            "a tactile process is periodic: give it `period = \"10 ms\"` (50–1000 Hz)",
        ));
    };
    let period = check_period(period).map_err(|e| setting(ctx, e))?;

    let mut out: Output<TactileSample> = Output::new(&ctx.node, service::TACTILE_SAMPLE)?;
    let mut backend = match ctx.spec.backend.as_str() {
        "sim" => {
            let max_age = ctx
                .spec
                .inputs
                .iter()
                .find(|i| i.topic == service::WORLD_TACTILE)
                .and_then(|i| i.max_age);
            Backend::Sim(Box::new(Input::new(
                &ctx.node,
                service::WORLD_TACTILE,
                max_age,
            )?))
        }
        "serial" => Backend::Serial(
            SerialReader::spawn(params.serial())
                .map_err(|e| setting(ctx, format!("cannot start the serial reader: {e}")))?,
        ),
        _ => {
            let recording = Recording::load(Path::new(&params.file))
                .map_err(|e| RuntimeError::Other(e.to_string()))?;
            if recording.n_tactels != params.n_tactels {
                return Err(setting(
                    ctx,
                    format!(
                        "{} has {} force columns but `n_tactels` = {}",
                        params.file, recording.n_tactels, params.n_tactels
                    ),
                ));
            }
            Backend::Replay(Player::new(
                recording,
                monotonic_ns() + period.as_nanos() as u64,
                params.repeat,
            ))
        }
    };
    let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
    let mut stats = loop_stats();
    let mut failure: Option<RuntimeError> = None;
    let mut published = 0u64;
    let mut wrong_size = 0u64;
    tracing::info!(process = %ctx.spec.name, backend = %ctx.spec.backend, "sampling {} tactels every {period:?}", params.n_tactels);

    run_periodic(period, ctx.spec.deadline, &[], &mut stats, |tick, stats| {
        if tick.input {
            return Flow::Continue;
        }
        let (reading, state, counts): (Option<Reading>, ProcessState, _) = match &mut backend {
            Backend::Sim(world) => match world.latest(tick.now_ns) {
                Ok(sample) => (
                    sample.map(|s| from_world(&s, tick.now_ns)),
                    ProcessState::Running,
                    Some(world.counts()),
                ),
                Err(e) => {
                    failure = Some(e);
                    return Flow::Stop;
                }
            },
            Backend::Serial(reader) => {
                let state = if reader.stats().connected {
                    ProcessState::Running
                } else {
                    ProcessState::Degraded
                };
                (reader.latest().0, state, None)
            }
            Backend::Replay(player) => {
                if player.finished() {
                    return Flow::Stop;
                }
                (player.poll(tick.now_ns), ProcessState::Running, None)
            }
        };
        if let Some(r) = reading {
            if r.n_tactels as usize == params.n_tactels {
                if let Err(e) = out.send(r.to_sample()) {
                    failure = Some(e);
                    return Flow::Stop;
                }
                published += 1;
            } else {
                wrong_size += 1;
            }
        }
        let sent = match counts {
            Some(c) => liveness.tick(tick.now_ns, state, stats, &[c]),
            None => liveness.tick(tick.now_ns, state, stats, &[]),
        };
        if let Err(e) = sent {
            failure = Some(e);
            return Flow::Stop;
        }
        Flow::Continue
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    let serial = match &backend {
        Backend::Serial(r) => format!(", serial {:?}", r.stats()),
        _ => String::new(),
    };
    tracing::info!(
        process = %ctx.spec.name,
        "stopped: {} releases, {published} samples published, {wrong_size} readings of the wrong size, release lateness p99 {} µs max {} µs, {} deadline misses{serial}",
        stats.loop_count,
        stats.lateness.value_at_quantile(0.99) / 1000,
        stats.lateness.max() / 1000,
        stats.deadline_misses
    );
    Ok(())
}
