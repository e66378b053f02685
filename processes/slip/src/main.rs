//! `deftgrip-slip`: wiring of [`slip::Regulator`] to iceoryx2. Released by every
//! `tactile/sample` (with the graph's deadline), it also follows `grasp/phase` for probe, lift
//! and reset, and publishes one `slip/state` per accepted sample carrying the sample's origin
//! stamp.

use std::process::ExitCode;
use std::time::Duration;

use runtime::cycle::{Flow, loop_stats, run_triggered};
use runtime::liveness::Liveness;
use runtime::process::ProcessCtx;
use runtime::{Input, Output, RuntimeError, monotonic_ns};
use shm_types::service::{self, Topic};
use shm_types::{Phase, PhaseEvent, ProcessState, RejectReason, SlipState, TactileSample};
use slip::{Regulator, SlipParams};

/// Deadline when the graph gives none: two tactile periods at 100 Hz.
const DEFAULT_DEADLINE: Duration = Duration::from_millis(20);

fn main() -> ExitCode {
    runtime::process::main("slip", |ctx| run(&ctx))
}

fn max_age(ctx: &ProcessCtx, topic: Topic) -> Option<Duration> {
    ctx.spec
        .inputs
        .iter()
        .find(|i| i.topic == topic)
        .and_then(|i| i.max_age)
}

fn run(ctx: &ProcessCtx) -> Result<(), RuntimeError> {
    let params: SlipParams = ctx.params()?;
    let mut regulator = Regulator::new(&params).map_err(|e| {
        RuntimeError::Other(format!(
            "{}: process \"{}\": params: {e}",
            ctx.graph.path.display(),
            ctx.spec.name
        ))
    })?;
    if !ctx
        .spec
        .inputs
        .iter()
        .any(|i| i.topic == service::TACTILE_SAMPLE)
    {
        return Err(RuntimeError::Other(format!(
            "{}: process \"{}\" needs tactile/sample as an input (it is the trigger)",
            ctx.graph.path.display(),
            ctx.spec.name
        )));
    }
    let mut out: Output<SlipState> = Output::new(&ctx.node, service::SLIP_STATE)?;
    let samples: Input<TactileSample> = Input::new(
        &ctx.node,
        service::TACTILE_SAMPLE,
        max_age(ctx, service::TACTILE_SAMPLE),
    )?;
    let phases: Input<PhaseEvent> =
        Input::new(&ctx.node, service::PHASE, max_age(ctx, service::PHASE))?;
    let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
    let deadline = ctx.spec.deadline.unwrap_or(DEFAULT_DEADLINE);
    let mut stats = loop_stats();
    let mut failure: Option<RuntimeError> = None;
    tracing::info!(
        process = %ctx.spec.name,
        "slip regulator: n = {}, m = {}, H = {}, α = {} N, Γ {}, crush guard {} N, probe {} ms",
        params.n_tactels, params.buffer_m, params.threshold_h, params.alpha_n,
        params.covariance.name(), params.crush_guard_n, params.probe_ms
    );

    // What the regulator did over the present lift, logged when it ends.
    let mut lift: Option<Lift> = None;
    run_triggered(
        samples.listener(),
        deadline,
        &[phases.listener()],
        &mut stats,
        |tick, stats| {
            let result = (|| -> Result<(), RuntimeError> {
                // Phase transitions first, so a probe or lift applies to the sample that follows.
                while let Some(event) = phases.receive(monotonic_ns())? {
                    if let Some(l) = lift.take() {
                        tracing::info!(
                            process = %ctx.spec.name,
                            "lift ended: {} samples read as slip, F_G {:.2} → {:.2} N",
                            l.reads, l.from_n, l.to_n
                        );
                    }
                    regulator.on_phase(&event, event.stamp.origin_ns);
                    if event.to == Phase::Transport.code() {
                        lift = Some(Lift {
                            reads: 0,
                            from_n: event.grip_n,
                            to_n: event.grip_n,
                        });
                        tracing::info!(
                            process = %ctx.spec.name,
                            "lift from F_des {:.2} N: d_max {:.3?} N, a rise of {:.3} N or more blanks",
                            event.grip_n, regulator.d_max(), regulator.readable_rise_n()
                        );
                    }
                }
                while let Some(sample) = samples.receive(monotonic_ns())? {
                    if !regulator.accepts(&sample) {
                        samples.reject(RejectReason::Range);
                        continue;
                    }
                    let state = regulator.step(&sample, sample.stamp.origin_ns);
                    if let Some(l) = lift.as_mut() {
                        l.reads += u32::from(state.flags & SlipState::SLIP != 0);
                        l.to_n = state.setpoint_n;
                    }
                    out.send(state)?;
                }
                let state = if tick.timed_out {
                    ProcessState::Degraded
                } else {
                    ProcessState::Running
                };
                liveness.tick(
                    tick.now_ns,
                    state,
                    stats,
                    &[samples.counts(), phases.counts()],
                )
            })();
            match result {
                Ok(()) => Flow::Continue,
                Err(e) => {
                    failure = Some(e);
                    Flow::Stop
                }
            }
        },
    )?;
    if let Some(e) = failure {
        return Err(e);
    }
    tracing::info!(
        process = %ctx.spec.name,
        "stopped after {} samples, {} deadline misses",
        stats.loop_count, stats.deadline_misses
    );
    Ok(())
}

/// One lift of the regulator (Transport to the next phase), for the log.
struct Lift {
    /// Samples with β > 0.
    reads: u32,
    /// F_des at the lift, N.
    from_n: f32,
    /// F_G now, N.
    to_n: f32,
}
