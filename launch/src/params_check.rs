//! `deftgrip check` also reads each process's `[process.params]` the way the process will
//! ([`Graph::checked_params`]), so a misspelt key or an out-of-range value is found before
//! anything starts, with the same message the process would give. For the processes on the
//! process contract it also checks the entry's inputs against the ports the process declares.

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
        "vision" => {
            graph.checked_params::<vision::VisionParams>(p)?;
        }
        "tactile" => {
            graph.checked_params::<tactile::TactileParams>(p)?;
            tactile::process::Tactile::PORTS
                .check(p)
                .map_err(|e| anyhow!("{}: {e}", graph.path.display()))?;
        }
        "actuator" => contract::<actuator::process::Actuator>(graph, p)?,
        "recorder" => {
            graph.checked_params::<recorder::RecorderParams>(p)?;
        }
        "world" => {
            graph.checked_params::<world::params::WorldParams>(p)?;
        }
        "camera" => {
            graph.params::<camera::CameraParams>(p)?;
        }
        _ => return Ok(false),
    }
    Ok(true)
}
