//! `deftgrip-smoke-producer`: wiring of [`smoke::Producer`] to iceoryx2.

use runtime::cycle::{Flow, loop_stats, run_periodic};
use runtime::liveness::Liveness;
use runtime::{Input, Output, Release, RuntimeError, monotonic_ns};
use shm_types::{ProcessState, TactileSample, service};
use smoke::{Latency, Producer, ProducerParams, Summary};
use std::process::ExitCode;

fn main() -> ExitCode {
    runtime::process::main("smoke-producer", |ctx| {
        let params: ProducerParams = ctx.params()?;
        let Release::Periodic(period) = ctx.spec.release else {
            return Err(RuntimeError::Process(format!(
                "process \"{}\" needs a period",
                ctx.spec.name
            )));
        };
        let mut ping: Output<TactileSample> = Output::new(&ctx.node, service::SMOKE_PING)?;
        let pong: Option<Input<TactileSample>> = match ctx
            .spec
            .inputs
            .iter()
            .find(|i| i.topic == service::SMOKE_PONG)
        {
            Some(i) => Some(Input::new(&ctx.node, service::SMOKE_PONG, i.max_age)?),
            None => None,
        };
        let mut liveness = Liveness::new(&ctx.node, ctx.grant.clone())?;
        let mut producer = Producer::new(&params);
        let mut round_trip = Latency::default();
        let mut stats = loop_stats();
        let linger_ns = params.linger_ms * 1_000_000;
        let connect_deadline = monotonic_ns() + 10_000_000_000;
        let mut finished_at: Option<u64> = None;
        let mut failure: Option<RuntimeError> = None;
        let inputs: Vec<_> = pong.iter().map(Input::listener).collect();
        run_periodic(
            period,
            ctx.spec.deadline,
            &inputs,
            &mut stats,
            |tick, stats| {
                let now = tick.now_ns;
                if tick.input {
                    // An echo arrived between releases: take it now, so the round trip is measured
                    // when it ends, not at the next release.
                    return match receive_echoes(pong.as_ref(), &mut round_trip) {
                        Ok(()) => Flow::Continue,
                        Err(e) => {
                            failure = Some(e);
                            Flow::Stop
                        }
                    };
                }
                // Start when the consumer listens, so the first samples are not lost.
                if ping.subscribers() == 0 && now < connect_deadline {
                    return Flow::Continue;
                }
                if let Some(sample) = producer.step(now) {
                    if let Err(e) = ping.send(sample) {
                        failure = Some(e.into());
                        return Flow::Stop;
                    }
                } else if finished_at.is_none() {
                    finished_at = Some(now);
                }
                if let Err(e) = receive_echoes(pong.as_ref(), &mut round_trip) {
                    failure = Some(e);
                    return Flow::Stop;
                }
                let counts = pong.as_ref().map(Input::counts).unwrap_or_default();
                if let Err(e) = liveness.tick(now, ProcessState::Running, stats, &[counts]) {
                    failure = Some(e);
                    return Flow::Stop;
                }
                match finished_at {
                    Some(t)
                        if pong.is_none()
                            || round_trip.len() >= producer.sent()
                            || now - t > linger_ns =>
                    {
                        Flow::Stop
                    }
                    _ => Flow::Continue,
                }
            },
        )?;
        if let Some(e) = failure {
            return Err(e);
        }
        let (p50_us, p99_us, max_us) = round_trip.percentiles_us();
        let counts = pong.as_ref().map(Input::counts).unwrap_or_default();
        let summary = Summary {
            process: ctx.spec.name.clone(),
            sent: producer.sent(),
            received: round_trip.len(),
            rejected: counts.rejected_total(),
            gaps: counts.gaps,
            foreign: 0,
            sources: Vec::new(),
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

fn receive_echoes(
    pong: Option<&Input<TactileSample>>,
    round_trip: &mut Latency,
) -> Result<(), RuntimeError> {
    let Some(input) = pong else { return Ok(()) };
    while let Some(echo) = input.receive(monotonic_ns())? {
        round_trip.record(echo.stamp.origin_ns, monotonic_ns());
    }
    Ok(())
}
