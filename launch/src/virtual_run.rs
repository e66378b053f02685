//! `deftgrip run --virtual`: the main job of a graph on the virtual-clock executor — the
//! world's object sequence picked one after the other by the graph's own processes and params
//! ([`CellConfig::from_graph`]), faster than real time and deterministic for a seed — printed
//! as the same pick table as the realtime run ([`job::markdown`]).
//!
//! Pick k of the sequence gets the world seed `seed + k`, as the realtime world process seeds
//! its k-th presentation, so the placements of `deftgrip run --seed S` and
//! `deftgrip run --virtual --seed S` are the same.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use grasp::GraspParams;
use runtime::graph::Graph;
use shm_types::{Phase, service};
use world::params::WorldParams;

use crate::job::{self, PickRow};
use crate::lockstep::{self, Cell, CellConfig};

/// The world entry's params of `graph` and the objects it presents, pick by pick.
pub fn sequence(graph: &Graph) -> Result<(WorldParams, Vec<(u32, world::ObjectSpec)>)> {
    let world = lockstep::entry(graph, "world")?;
    let wp: WorldParams = graph.params(world)?;
    let library = wp.library()?;
    let sequence = wp
        .sequence(&library)
        .map_err(|e| anyhow::anyhow!("{}: {}.{e}", graph.path.display(), world.name))?;
    Ok((wp, sequence))
}

/// The picks of one virtual run of `graph` with world seed `seed` (the graph's own when
/// `None`).
pub fn picks(graph: &Graph, seed: Option<u64>) -> Result<(u64, Vec<PickRow>)> {
    let (wp, sequence) = sequence(graph)?;
    let seed = seed
        .or(wp.seed)
        .unwrap_or(world::WorldConfig::default().seed);
    let grasp = lockstep::entry(graph, "grasp")?;
    let gp: GraspParams = graph.params(grasp)?;
    let budget_ns = graph
        .chains
        .iter()
        .find(|c| c.from == service::TACTILE_SAMPLE || c.to == service::ACTUATOR_STATE)
        .map_or(80_000_000, |c| c.budget.as_nanos() as u64);
    let n = (gp.picks as usize).min(sequence.len());
    if n == 0 {
        bail!(
            "{}: the grasp process has no picks to run",
            graph.path.display()
        );
    }
    let mut rows = Vec::with_capacity(n);
    for (k, (_, object)) in sequence.iter().take(n).enumerate() {
        let cfg = CellConfig::from_graph(graph, object, gp.sensing, seed.wrapping_add(k as u64))?;
        let mut cell = Cell::new(&cfg)?;
        let o = cell
            .run_pick()
            .with_context(|| format!("pick {} ({})", k + 1, object.name))?;
        let phases: Vec<String> = cell.phases().iter().map(|p| p.name().to_string()).collect();
        // As the realtime observer names it: the phase a failed pick failed in, or Release.
        let outcome = if o.reached_end {
            Phase::Release.name().to_string()
        } else {
            phases
                .iter()
                .rev()
                .find(|p| p.as_str() != Phase::Failed.name())
                .cloned()
                .unwrap_or_else(|| Phase::Idle.name().to_string())
        };
        let ms = |ns: u64| ns as f64 * 1e-6;
        rows.push(PickRow {
            object: object.name.clone(),
            success: o.success,
            damaged: o.damaged || o.crushed,
            dropped: o.dropped,
            peak_force_n: o.peak_force_n,
            slips_corrected: o.slips_corrected,
            latency_samples: u64::from(o.corrections_applied),
            slip_to_applied_p50_ms: ms(o.slip_to_applied_ns[0]),
            slip_to_applied_p99_ms: ms(o.slip_to_applied_ns[1]),
            budget_misses: u32::from(o.slip_to_applied_ns[1] > budget_ns),
            outcome,
            duration_s: o.duration_s,
            phases,
            unholdable: o.unholdable,
        });
    }
    Ok((seed, rows))
}

/// Runs `deftgrip run --virtual` and writes `picks.md` and `picks.json` into `dir`.
pub fn run(graph: &Graph, seed: Option<u64>, dir: &Path) -> Result<Vec<PathBuf>> {
    let started = Instant::now();
    let (seed, rows) = picks(graph, seed)?;
    let mut md = job::markdown(&graph.name, &rows);
    let virtual_s: f64 = rows.iter().map(|r| r.duration_s).sum();
    md += &format!(
        "\nVirtual-clock executor, world seed {seed}: {virtual_s:.1} s of cell time in {:.1} s.\n",
        started.elapsed().as_secs_f64()
    );
    print!("{md}");
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let md_path = dir.join("picks.md");
    std::fs::write(&md_path, &md).with_context(|| format!("writing {}", md_path.display()))?;
    let json = dir.join("picks.json");
    std::fs::write(&json, serde_json::to_string_pretty(&rows)?)
        .with_context(|| format!("writing {}", json.display()))?;
    Ok(vec![md_path, json])
}
