//! `deftgrip check` also reads each process's `[process.params]` the way the process will
//! ([`Graph::checked_params`]), so a misspelt key or an out-of-range value is found before
//! anything starts, with the same message the process would give.

use anyhow::Result;
use runtime::graph::{Graph, ProcessSpec};

/// Checks the params of `p`; `Ok(false)` when this kind's params are read only by the process.
pub fn check(graph: &Graph, p: &ProcessSpec) -> Result<bool> {
    match p.kind.as_str() {
        "grasp" => {
            graph.checked_params::<grasp::GraspParams>(p)?;
        }
        "slip" => {
            graph.checked_params::<slip::SlipParams>(p)?;
        }
        "vision" => {
            graph.checked_params::<vision::VisionParams>(p)?;
        }
        "tactile" => {
            graph.checked_params::<tactile::TactileParams>(p)?;
        }
        "actuator" => {
            graph.checked_params::<actuator::ActuatorParams>(p)?;
        }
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
