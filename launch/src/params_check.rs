//! `deftgrip check` also reads each process's `[process.params]` the way the process will
//! ([`Graph::checked_params`]), so a misspelt key or an out-of-range value is found before
//! anything starts, with the same message the process would give. For the processes on the
//! process contract (all but the recorder and the live view) it also checks the entry's inputs
//! and outputs against the ports the process declares.

use anyhow::{Result, anyhow};
use runtime::contract::Process;
use runtime::graph::{Graph, ProcessSpec};

/// The params and the ports of a contract process `P`, as its executor checks them.
fn contract<P: Process>(graph: &Graph, p: &ProcessSpec) -> Result<()> {
    graph.checked_params::<P::Params>(p)?;
    P::PORTS
        .check(p)
        .map_err(|e| anyhow!("{}: {e}", graph.path.display()))
}

/// Checks the params of `p`; `Ok(false)` when this kind's params are read only by the process.
pub fn check(graph: &Graph, p: &ProcessSpec) -> Result<bool> {
    match p.kind.as_str() {
        "grasp" => contract::<grasp::process::Grasp>(graph, p)?,
        "slip" => contract::<slip::process::Slip>(graph, p)?,
        "arm" => contract::<arm::process::Arm>(graph, p)?,
        "fake-mg400" => contract::<arm::cell::FakeCell<arm::cell::Mg400Fake>>(graph, p)?,
        "fake-ur" => contract::<arm::cell::FakeCell<arm::cell::UrFake>>(graph, p)?,
        "vision" => contract::<vision::process::VisionProcess>(graph, p)?,
        "tactile" => contract::<tactile::process::Tactile>(graph, p)?,
        "actuator" => contract::<actuator::process::Actuator>(graph, p)?,
        "recorder" => {
            graph.checked_params::<recorder::RecorderParams>(p)?;
        }
        "live" => {
            graph.checked_params::<live::LiveParams>(p)?;
        }
        "world" => contract::<world::process::WorldProcess>(graph, p)?,
        "camera" => contract::<camera::process::Camera>(graph, p)?,
        _ => return Ok(false),
    }
    Ok(true)
}
