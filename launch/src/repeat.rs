//! `deftgrip run --repeat N [--seed S]`: the main job over seeds S, S+1, …, S+N−1 (realtime or
//! on the virtual clock), each run in its own folder `seed-<s>/`, and one table over all picks,
//! per food: placed undamaged, damaged, dropped, put back, and the force economy — the pick's
//! peak grip per finger over the least constant grip that carries that object along the cell's
//! path on that seed ([`lockstep::least_holding_grip`], the world's truth).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use grasp::GraspParams;
use runtime::graph::Graph;

use crate::job::PickRow;
use crate::lockstep::{self, CellConfig};

/// One food's picks over the seeds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FoodTally {
    /// Object name.
    pub object: String,
    /// Picks.
    pub picks: usize,
    /// Placed without damage.
    pub placed_undamaged: usize,
    /// Damaged (placed or not).
    pub damaged: usize,
    /// Dropped.
    pub dropped: usize,
    /// Put back as unholdable.
    pub put_back: usize,
    /// Force economy of each pick whose object some constant grip holds.
    pub economy: Vec<f64>,
}

/// The median of `v` (0 when empty).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

/// Tallies the runs `(seed, rows)` of `graph` per food, in the order foods first appear.
pub fn tally(graph: &Graph, runs: &[(u64, Vec<PickRow>)]) -> Result<Vec<FoodTally>> {
    let (_, sequence) = crate::virtual_run::sequence(graph)?;
    let gp: GraspParams = graph.params(lockstep::entry(graph, "grasp")?)?;
    let mut out: Vec<FoodTally> = Vec::new();
    for (seed, rows) in runs {
        for (k, r) in rows.iter().enumerate() {
            let i = match out.iter().position(|t| t.object == r.object) {
                Some(i) => i,
                None => {
                    out.push(FoodTally {
                        object: r.object.clone(),
                        ..FoodTally::default()
                    });
                    out.len() - 1
                }
            };
            let t = &mut out[i];
            t.picks += 1;
            t.placed_undamaged += usize::from(r.success && !r.damaged);
            t.damaged += usize::from(r.damaged);
            t.dropped += usize::from(r.dropped);
            t.put_back += usize::from(r.unholdable);
            if let Some((_, spec)) = sequence.get(k).filter(|(_, s)| s.name == r.object) {
                let cfg =
                    CellConfig::from_graph(graph, spec, gp.sensing, seed.wrapping_add(k as u64))?;
                if let Some(least) = lockstep::least_holding_grip(&cfg) {
                    t.economy
                        .push(f64::from(r.peak_force_n) / 2.0 / f64::from(least));
                }
            }
        }
    }
    Ok(out)
}

/// The table over all picks, as markdown.
pub fn markdown(graph: &Graph, seeds: &[u64], executor: &str, foods: &[FoodTally]) -> String {
    let mut s = format!(
        "# deftgrip run — graph \"{}\", {executor}, seeds {}\n\n",
        graph.name,
        seeds
            .iter()
            .map(u64::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    );
    s += "Judged from the simulated cell's ground truth. Economy: peak grip per finger ÷ the least constant grip that carries the object along the path on that seed (median over the picks).\n\n";
    s += "| object | picks | placed undamaged | damaged | dropped | put back | economy (median) |\n|---|---|---|---|---|---|---|\n";
    let mut all = FoodTally::default();
    for t in foods {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {:.2} |",
            t.object,
            t.picks,
            t.placed_undamaged,
            t.damaged,
            t.dropped,
            t.put_back,
            median(&t.economy)
        );
        all.picks += t.picks;
        all.placed_undamaged += t.placed_undamaged;
        all.damaged += t.damaged;
        all.dropped += t.dropped;
        all.put_back += t.put_back;
        all.economy.extend(&t.economy);
    }
    let _ = writeln!(
        s,
        "| **all** | {} | {} | {} | {} | {} | {:.2} |",
        all.picks,
        all.placed_undamaged,
        all.damaged,
        all.dropped,
        all.put_back,
        median(&all.economy)
    );
    s
}

/// Reads the picks a run wrote into `dir`.
pub fn read_picks(dir: &Path) -> Result<Vec<PickRow>> {
    let path = dir.join("picks.json");
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median(&[]), 0.0);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
    }
}
