//! The hop delays of a graph as the realtime executor measured them, for the virtual-clock
//! executor (DESIGN §1 (b)): a message that process P receives on topic A reaches P's step
//! after a delay drawn from what the realtime graph measured for the hop `A → P → B` (the
//! publish time of B minus the publish time of the A with the same `origin_ns`: wake-up,
//! scheduling and P's own compute time). The virtual cell is therefore never faster than the
//! product it stands in for.
//!
//! A model is a TOML file beside the graph, `<graph stem>.delays.toml`, written by
//! `deftgrip delays RUN_DIR` from the recording of a realtime run ([`fit`]); each hop keeps the
//! delay at fixed quantiles, and [`Sampler::draw`] inverts that piecewise-linear distribution
//! with a seeded stream, so a virtual run stays deterministic for its seed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use recording::read::{self, RecordedMessage};
use runtime::graph::Graph;
use serde::{Deserialize, Serialize};
use shm_types::Stamp;
use supervisor::Plan;
use supervisor::latency::{Latency, OriginRing};

/// The quantiles a model keeps of each hop.
pub const QUANTILES: [f64; 11] = [0.0, 0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95, 0.99, 0.999, 1.0];

/// The `from` of a source's own hop: from the capture of the data (`origin_ns`) to the
/// publication of the message that carries it.
pub const CAPTURE: &str = "capture";

/// Hops with fewer measured samples than this are left out of a fitted model.
const MIN_SAMPLES: u64 = 20;

/// One hop's delay distribution.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HopDelay {
    /// The input topic.
    pub from: String,
    /// The process (graph entry name) that receives it.
    pub process: String,
    /// The output topic published with the input's origin.
    pub to: String,
    /// Samples measured.
    pub count: u64,
    /// Delay at each of [`DelayModel::quantiles`], microseconds (non-decreasing).
    pub delay_us: Vec<f64>,
}

/// The measured hop delays of one graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DelayModel {
    /// `[graph] name` of the graph measured.
    pub graph: String,
    /// What was measured: the run and machine, for the reader.
    pub source: String,
    /// Quantiles of every hop's `delay_us`, from 0 to 1.
    pub quantiles: Vec<f64>,
    /// The hops.
    #[serde(rename = "hop")]
    pub hops: Vec<HopDelay>,
}

impl DelayModel {
    /// Where the model of `graph` lives: `<graph stem>.delays.toml` beside the graph file.
    pub fn path_for(graph: &Graph) -> PathBuf {
        let stem = graph
            .path
            .file_stem()
            .map_or_else(|| "graph".into(), |s| s.to_string_lossy().into_owned());
        graph.path.with_file_name(format!("{stem}.delays.toml"))
    }

    /// Reads and checks a model file.
    pub fn load(path: &Path) -> Result<DelayModel> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the delay model {}", path.display()))?;
        let model: DelayModel = toml::from_str(&text)
            .with_context(|| format!("{}: not a delay model", path.display()))?;
        model
            .validate()
            .with_context(|| format!("{}: invalid delay model", path.display()))?;
        Ok(model)
    }

    /// The model beside `graph`, checked against it; `None` when the graph has none.
    pub fn beside(graph: &Graph) -> Result<Option<DelayModel>> {
        let path = Self::path_for(graph);
        if !path.exists() {
            return Ok(None);
        }
        let model = Self::load(&path)?;
        if model.graph != graph.name {
            bail!(
                "{}: measured on graph \"{}\", not \"{}\"",
                path.display(),
                model.graph,
                graph.name
            );
        }
        Ok(Some(model))
    }

    fn validate(&self) -> Result<()> {
        let q = &self.quantiles;
        if q.len() < 2 || q[0] != 0.0 || q[q.len() - 1] != 1.0 || q.windows(2).any(|w| w[0] >= w[1])
        {
            bail!("quantiles must rise strictly from 0 to 1; got {q:?}");
        }
        for h in &self.hops {
            if h.delay_us.len() != q.len() {
                bail!(
                    "hop {} → {} → {}: {} delays for {} quantiles",
                    h.from,
                    h.process,
                    h.to,
                    h.delay_us.len(),
                    q.len()
                );
            }
            if h.delay_us.iter().any(|d| !d.is_finite() || *d < 0.0)
                || h.delay_us.windows(2).any(|w| w[0] > w[1])
            {
                bail!(
                    "hop {} → {} → {}: delays must be finite, ≥ 0 and non-decreasing; got {:?}",
                    h.from,
                    h.process,
                    h.to,
                    h.delay_us
                );
            }
        }
        Ok(())
    }

    /// The hop a message of `topic` takes into `process`: the measured hop from that topic
    /// through that process with the most samples; else that process's best-measured hop from
    /// any input (its wake-up and compute time). `None` when the process has no measured hop
    /// from an input (a source's capture hop does not stand for its wake-up).
    pub fn hop(&self, topic: &str, process: &str) -> Option<&HopDelay> {
        let best = |f: &dyn Fn(&HopDelay) -> bool| {
            self.hops
                .iter()
                .filter(|h| h.process == process && f(h))
                .max_by_key(|h| h.count)
        };
        best(&|h| h.from == topic).or_else(|| best(&|h| h.from != CAPTURE))
    }

    /// The measured hop `from → process → to`, if there is one.
    pub fn hop_to(&self, from: &str, process: &str, to: &str) -> Option<&HopDelay> {
        self.hops
            .iter()
            .find(|h| h.from == from && h.process == process && h.to == to)
    }

    /// Writes the model as TOML with a comment header.
    pub fn write(&self, path: &Path) -> Result<()> {
        let body = toml::to_string(self).context("encoding the delay model")?;
        let text = format!(
            "# Hop delays of graph \"{}\" measured on the realtime executor, for the virtual-clock\n\
             # executor (`deftgrip trials`, `deftgrip run --virtual`). Written by\n\
             # `deftgrip delays RUN_DIR`; delay_us holds each hop's delay at `quantiles`.\n\n{body}",
            self.graph
        );
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    }
}

impl HopDelay {
    /// The delay at quantile `u` (0 to 1) of this hop, nanoseconds: linear between the
    /// model's quantile points.
    pub fn at(&self, quantiles: &[f64], u: f64) -> u64 {
        let u = u.clamp(0.0, 1.0);
        let i = quantiles
            .windows(2)
            .position(|w| u <= w[1])
            .unwrap_or(quantiles.len() - 2);
        let (q0, q1) = (quantiles[i], quantiles[i + 1]);
        let (d0, d1) = (self.delay_us[i], self.delay_us[i + 1]);
        let f = if q1 > q0 { (u - q0) / (q1 - q0) } else { 0.0 };
        ((d0 + f * (d1 - d0)) * 1e3).round() as u64
    }
}

/// Draws hop delays for a virtual run, deterministically for a seed.
#[derive(Debug, Clone)]
pub struct Sampler {
    model: Option<DelayModel>,
    rng: world::rng::Stream,
    /// What an unmeasured hop takes, nanoseconds.
    fallback_ns: u64,
}

impl Sampler {
    /// A sampler of `model` (or of the fixed `fallback_ns` for every hop when there is none)
    /// seeded with `seed`.
    pub fn new(model: Option<DelayModel>, seed: u64, fallback_ns: u64) -> Sampler {
        Sampler {
            model,
            // A stream of its own, so that delays do not shift the world's noise.
            rng: world::rng::Stream::new(seed, 0xde1a),
            fallback_ns,
        }
    }

    /// One delay, nanoseconds, of the hop `from → process → to` when it was measured; `None`
    /// (and no draw) otherwise.
    pub fn draw_exact(&mut self, from: &str, process: &str, to: &str) -> Option<u64> {
        let m = self.model.as_ref()?;
        let h = m.hop_to(from, process, to)?;
        Some(h.at(&m.quantiles, self.rng.uniform()))
    }

    /// One delay, nanoseconds, of a message of `topic` into `process`.
    pub fn draw(&mut self, topic: &str, process: &str) -> u64 {
        let u = self.rng.uniform();
        match &self.model {
            Some(m) => m
                .hop(topic, process)
                .map_or(self.fallback_ns, |h| h.at(&m.quantiles, u)),
            None => self.fallback_ns,
        }
    }
}

/// One stamp read from a recording.
#[derive(Debug, Clone, Copy)]
struct Seen {
    topic: usize,
    stamp: Stamp,
}

#[derive(Deserialize)]
struct StampOnly {
    stamp: StampJson,
}

#[derive(Deserialize)]
struct StampJson {
    seq: u64,
    origin_ns: u64,
    publish_ns: u64,
    source: u32,
    #[serde(default)]
    epoch: u32,
}

/// Fits the delay model of `graph` from the recordings (MCAP files or run folders) of a
/// realtime run of it. Every hop of the graph whose input and output topics were recorded is
/// measured as the supervisor measures it, once per origin (a state re-published with the
/// same origin, such as a held grip, is the same hop, not a longer one).
pub fn fit(graph: &Graph, inputs: &[PathBuf], source: &str) -> Result<DelayModel> {
    let plan = Plan::new(graph)?;
    let files = read::expand(inputs)?;
    if files.is_empty() {
        bail!("no MCAP file among {inputs:?}");
    }
    let mut seen: Vec<Seen> = Vec::new();
    for path in &files {
        let info = read::read_file(path, |m: &RecordedMessage<'_>| -> Result<()> {
            let Some(topic) = plan.topics.iter().position(|t| t.name == m.topic) else {
                return Ok(());
            };
            let s: StampOnly = serde_json::from_slice(m.data)
                .with_context(|| format!("{}: message {} has no stamp", m.topic, m.index))?;
            seen.push(Seen {
                topic,
                stamp: Stamp {
                    seq: s.stamp.seq,
                    origin_ns: s.stamp.origin_ns,
                    publish_ns: s.stamp.publish_ns,
                    source: s.stamp.source,
                    epoch: s.stamp.epoch,
                },
            });
            Ok(())
        })
        .with_context(|| format!("reading {}", path.display()))??;
        if let Some(why) = info.stopped {
            eprintln!("{}: read up to a cut-off end ({why})", path.display());
        }
    }
    // The recorder logs in its own receive order; a hop's input is published before its
    // output, so match in publish order.
    seen.sort_by_key(|s| s.stamp.publish_ns);
    let mut rings = vec![OriginRing::new(512); plan.topics.len()];
    // Capture → publish of every (topic, publisher): a source's own delay (the camera's
    // render, the sampler's wait for the newest reading) where no hop into it was recorded.
    let mut capture: BTreeMap<(usize, u32), Latency> = BTreeMap::new();
    let mut hists: Vec<Latency> = plan.hops.iter().map(|_| Latency::new(None)).collect();
    let mut last_origin: Vec<Option<u64>> = vec![None; plan.hops.len()];
    for s in &seen {
        for (h, hop) in plan.hops.iter().enumerate() {
            if hop.to != s.topic
                || hop.process != s.stamp.source
                || last_origin[h] == Some(s.stamp.origin_ns)
            {
                continue;
            }
            if let Some(start) = rings[hop.from]
                .publish_of(s.stamp.origin_ns)
                .filter(|&p| p <= s.stamp.publish_ns)
            {
                hists[h].record(s.stamp.publish_ns - start);
                last_origin[h] = Some(s.stamp.origin_ns);
            }
        }
        rings[s.topic].push(s.stamp.origin_ns, s.stamp.publish_ns, s.stamp.source);
        capture
            .entry((s.topic, s.stamp.source))
            .or_insert_with(|| Latency::new(None))
            .record(s.stamp.publish_ns.saturating_sub(s.stamp.origin_ns));
    }
    let names: BTreeMap<u32, &str> = plan
        .processes
        .iter()
        .map(|p| (p.id, p.name.as_str()))
        .collect();
    let quantiles_us = |l: &Latency| -> Vec<f64> {
        QUANTILES
            .iter()
            .map(|&q| (l.value_at_quantile(q) as f64 / 1e3 * 10.0).round() / 10.0)
            .collect()
    };
    let name = |id: u32| names.get(&id).copied().unwrap_or("?").to_string();
    let mut hops: Vec<HopDelay> = plan
        .hops
        .iter()
        .zip(&hists)
        .filter(|(_, l)| l.count() >= MIN_SAMPLES)
        .map(|(hop, l)| HopDelay {
            from: plan.topics[hop.from].name.to_string(),
            process: name(hop.process),
            to: plan.topics[hop.to].name.to_string(),
            count: l.count(),
            delay_us: quantiles_us(l),
        })
        .collect();
    for ((topic, source), l) in &capture {
        let measured_into = plan
            .hops
            .iter()
            .zip(&hists)
            .any(|(h, l)| h.to == *topic && h.process == *source && l.count() > 0);
        if !measured_into && l.count() >= MIN_SAMPLES && names.contains_key(source) {
            hops.push(HopDelay {
                from: CAPTURE.into(),
                process: name(*source),
                to: plan.topics[*topic].name.to_string(),
                count: l.count(),
                delay_us: quantiles_us(l),
            });
        }
    }
    let model = DelayModel {
        graph: graph.name.clone(),
        source: source.to_string(),
        quantiles: QUANTILES.to_vec(),
        hops,
    };
    model.validate()?;
    Ok(model)
}

/// `deftgrip delays RUN…`: fit a graph's delay model from a realtime run's recording.
#[derive(Debug, clap::Args)]
pub struct DelaysArgs {
    /// Run folders or MCAP files of a realtime run of the graph.
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// The graph that was run.
    #[arg(long, default_value = "launch/graphs/sim-cell.toml")]
    pub graph: PathBuf,
    /// Where to write the model (default: `<graph stem>.delays.toml` beside the graph).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A line saying what was measured (machine, date), kept in the model's `source`.
    #[arg(long, default_value = "")]
    pub note: String,
}

/// Runs `deftgrip delays`.
pub fn command(args: &DelaysArgs) -> Result<()> {
    let graph = Graph::load(&args.graph)?;
    let names: Vec<String> = args
        .inputs
        .iter()
        .map(|p| p.display().to_string())
        .collect();
    let source = if args.note.is_empty() {
        names.join(", ")
    } else {
        format!("{} ({})", names.join(", "), args.note)
    };
    let model = fit(&graph, &args.inputs, &source)?;
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| DelayModel::path_for(&graph));
    println!("hop delays of graph \"{}\", microseconds:", graph.name);
    println!(
        "{:<58} {:>7} {:>9} {:>9} {:>9} {:>9}",
        "hop", "count", "p0", "p50", "p99", "max"
    );
    let at = |h: &HopDelay, q: f64| {
        model
            .quantiles
            .iter()
            .position(|x| *x == q)
            .map_or(0.0, |i| h.delay_us[i])
    };
    for h in &model.hops {
        println!(
            "{:<58} {:>7} {:>9.1} {:>9.1} {:>9.1} {:>9.1}",
            format!("{} → {} → {}", h.from, h.process, h.to),
            h.count,
            at(h, 0.0),
            at(h, 0.5),
            at(h, 0.99),
            at(h, 1.0)
        );
    }
    model.write(&out)?;
    println!("wrote {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hop(from: &str, process: &str, count: u64, delay_us: Vec<f64>) -> HopDelay {
        HopDelay {
            from: from.into(),
            process: process.into(),
            to: "x".into(),
            count,
            delay_us,
        }
    }

    #[test]
    fn a_delay_is_linear_between_the_quantile_points() {
        let q = [0.0, 0.5, 1.0];
        let h = hop("a", "p", 100, vec![100.0, 200.0, 1000.0]);
        assert_eq!(h.at(&q, 0.0), 100_000);
        // Halfway between q = 0 (100 µs) and q = 0.5 (200 µs): 150 µs.
        assert_eq!(h.at(&q, 0.25), 150_000);
        assert_eq!(h.at(&q, 0.5), 200_000);
        // 0.75: halfway from 200 to 1000 µs = 600 µs.
        assert_eq!(h.at(&q, 0.75), 600_000);
        assert_eq!(h.at(&q, 1.0), 1_000_000);
    }

    #[test]
    fn a_message_takes_its_topics_hop_else_the_processs_best_measured_one() {
        let m = DelayModel {
            graph: "g".into(),
            source: String::new(),
            quantiles: vec![0.0, 1.0],
            hops: vec![
                hop("slip/state", "grasp", 50, vec![1.0, 2.0]),
                hop("vision/event", "grasp", 10, vec![5.0, 6.0]),
                hop("vision/event", "grasp", 30, vec![7.0, 8.0]),
            ],
        };
        assert_eq!(m.hop("vision/event", "grasp").unwrap().count, 30);
        // arm/state → grasp was never measured (grasp publishes nothing with its origin):
        // grasp's best-measured hop stands for its wake-up.
        assert_eq!(m.hop("arm/state", "grasp").unwrap().from, "slip/state");
        assert!(m.hop("slip/state", "actuator").is_none());
    }

    #[test]
    fn a_sampler_is_deterministic_for_its_seed_and_stays_inside_the_measured_range() {
        let m = DelayModel {
            graph: "g".into(),
            source: String::new(),
            quantiles: vec![0.0, 0.5, 1.0],
            hops: vec![hop("a", "p", 100, vec![100.0, 200.0, 900.0])],
        };
        let draws = |seed| {
            let mut s = Sampler::new(Some(m.clone()), seed, 1_000_000);
            (0..200).map(|_| s.draw("a", "p")).collect::<Vec<_>>()
        };
        let a = draws(3);
        assert_eq!(a, draws(3));
        assert_ne!(a, draws(4));
        assert!(a.iter().all(|d| (100_000..=900_000).contains(d)), "{a:?}");
        // An unmeasured process takes the fallback.
        let mut s = Sampler::new(Some(m), 1, 1_000_000);
        assert_eq!(s.draw("a", "q"), 1_000_000);
    }

    #[test]
    fn a_model_with_falling_delays_is_refused() {
        let m = DelayModel {
            graph: "g".into(),
            source: String::new(),
            quantiles: vec![0.0, 1.0],
            hops: vec![hop("a", "p", 100, vec![5.0, 2.0])],
        };
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("non-decreasing"), "{e}");
    }
}
