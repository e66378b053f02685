//! `deftgrip-smoke-consumer`: wiring of [`smoke::Consumer`] to iceoryx2.

use std::process::ExitCode;
use std::time::Duration;

use runtime::cycle::{Flow, loop_stats, run_triggered};
use runtime::liveness::Liveness;
use runtime::{Input, Output, RuntimeError, monotonic_ns};
use shm_types::{ProcessState, TactileSample, service};
use smoke::{Consumer, ConsumerParams, Summary};

fn main() -> ExitCode {
    runtime::process::main("smoke-consumer", |ctx| {
        let params: ConsumerParams = ctx.params()?;
        let spec = ctx
            .spec
            .inputs
            .iter()
            .find(|i| i.topic == service::SMOKE_PING)
            .ok_or_else(|| {
                RuntimeError::Process(format!(
                    "process \"{}\" needs smoke/ping as an input",
                    ctx.spec.name
                ))
            })?;
        // The echo publisher exists before we subscribe, so a producer that waits for its
        // subscriber also finds the echo ready.
        let mut pong: Option<Output<TactileSample>> = if params.echo {
            Some(Output::new(&ctx.node, service::SMOKE_PONG)?)
        } else {
            None
        };
        let ping: Input<TactileSample> = Input::new(&ctx.node, service::SMOKE_PING, spec.max_age)?;
        let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
        let mut consumer = Consumer::new(&params);
        let mut stats = loop_stats();
        let deadline = ctx.spec.deadline.unwrap_or(Duration::from_millis(100));
        let mut last_input_ns = monotonic_ns();
        let mut failure: Option<RuntimeError> = None;
        run_triggered(ping.listener(), deadline, &[], &mut stats, |tick, stats| {
            loop {
                let now = monotonic_ns();
                match ping.receive(now) {
                    Ok(Some(sample)) => {
                        last_input_ns = now;
                        if let (Some(echo), Some(out)) =
                            (consumer.step(&sample, now), pong.as_mut())
                            && let Err(e) = out.send(echo)
                        {
                            failure = Some(e.into());
                            return Flow::Stop;
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        failure = Some(e.into());
                        return Flow::Stop;
                    }
                }
            }
            if let Err(e) =
                liveness.tick(tick.now_ns, ProcessState::Running, stats, &[ping.counts()])
            {
                failure = Some(e);
                return Flow::Stop;
            }
            let idle = tick.now_ns.saturating_sub(last_input_ns) > consumer.idle_ns();
            if consumer.done() || idle {
                Flow::Stop
            } else {
                Flow::Continue
            }
        })?;
        if let Some(e) = failure {
            return Err(e);
        }
        let counts = ping.counts();
        let (p50_us, p99_us, max_us) = consumer.latency.percentiles_us();
        let summary = Summary {
            process: ctx.spec.name.clone(),
            sent: if params.echo {
                consumer.latency.len()
            } else {
                0
            },
            received: counts.accepted,
            rejected: counts.rejected_total(),
            gaps: counts.gaps,
            foreign: consumer.foreign,
            sources: consumer.sources.clone(),
            p50_us,
            p99_us,
            max_us,
            deadline_misses: stats.deadline_misses,
            lateness_max_us: stats.lateness.max() / 1_000,
        };
        println!(
            "SUMMARY {}",
            serde_json::to_string(&summary).map_err(|e| RuntimeError::Process(e.to_string()))?
        );
        Ok(())
    })
}
