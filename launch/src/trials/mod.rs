//! `deftgrip trials`: the papers' result tables reproduced on the simulated cell of a graph file
//! (`--graph`, default `launch/graphs/sim-cell.toml`: the graph `deftgrip run` runs), stepped
//! in-process on the virtual clock faster than real time ([`crate::lockstep`]).
//!
//! - [`paper000`]: Table I of paper 000 (12 foods × 10 trials, e_success and e_damage) beside
//!   the paper's figures and the constant-force baselines.
//! - [`paper001`]: paper 001's experiments.
//! - [`paper002`]: paper 002's collision detection (Tables I, II, false detections, rate) and
//!   its corrective movements (Fig. 5).

pub mod paper000;
pub mod paper001;
pub mod paper002;
pub mod random;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use grasp::Sensing;
use runtime::graph::Graph;

/// `deftgrip trials --paper N [--objects FILE] [--trials N] [--out DIR]`.
#[derive(Debug, clap::Args)]
pub struct TrialsArgs {
    /// Which paper: 000 (Table I), 001, 002.
    #[arg(long)]
    pub paper: Option<String>,
    /// Your own object library (TOML, as processes/world/objects.toml) instead of the paper's.
    #[arg(long)]
    pub objects: Option<PathBuf>,
    /// Trials per object.
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Base seed of the randomised placement and noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Folder for the report (markdown and JSON).
    #[arg(long, default_value = "docs/results")]
    pub out: PathBuf,
    /// The graph whose processes and params the virtual cell runs (its delay model, when it
    /// has one, beside it as `<stem>.delays.toml`).
    #[arg(long, default_value = "launch/graphs/sim-cell.toml")]
    pub graph: PathBuf,
    /// Paper 000: only these objects of the library, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    pub only: Vec<String>,
    /// Paper 000: tune vision's object HSV range to each food's colour (as a user does per food
    /// with `deftgrip vision`) instead of the graph's one range.
    #[arg(long)]
    pub object_hsv: bool,
    /// Paper 000 and `--random`: the sensing channels of the controller (vision, tactile,
    /// both). Default: paper 000's own (vision) for `--paper 000`, both for `--random`.
    #[arg(long, value_parser = ["vision", "tactile", "both"])]
    pub sensing: Option<String>,
    /// Instead of a paper: draw this many objects from wide property ranges nobody tuned for
    /// (`trials/random.rs`) and report success, damage and force economy by property bin.
    #[arg(long, conflicts_with = "paper")]
    pub random: Option<usize>,
}

fn sensing(name: Option<&str>, default: Sensing) -> Sensing {
    match name {
        Some("vision") => Sensing::Vision,
        Some("tactile") => Sensing::Tactile,
        Some("both") => Sensing::Both,
        _ => default,
    }
}

/// Runs the trials of one paper and writes its report.
pub fn command(args: &TrialsArgs) -> Result<ExitCode> {
    let graph = Graph::load(&args.graph)?;
    if let Some(n) = args.random {
        let report = random::run(&random::RandomOptions {
            n,
            seed: args.seed,
            sensing: sensing(args.sensing.as_deref(), Sensing::Both),
            threads: std::thread::available_parallelism().map_or(2, |n| n.get()),
            graph,
        })?;
        print!("{}", report.markdown());
        for p in report.write(&args.out)? {
            println!("wrote {}", p.display());
        }
        return Ok(ExitCode::SUCCESS);
    }
    let Some(paper) = &args.paper else {
        bail!("give --paper 000|001|002 or --random N");
    };
    match paper.trim_start_matches('0') {
        "" => {
            let opts = paper000::Paper000Options {
                sensing: sensing(args.sensing.as_deref(), Sensing::Vision),
                objects: args.objects.clone(),
                trials: args.trials,
                seed: args.seed,
                object_hsv: args.object_hsv,
                only: args.only.clone(),
                ..paper000::Paper000Options::new(graph)
            };
            let report = paper000::run(&opts)?;
            let paths = report.write(&args.out, paper000::PREAMBLE)?;
            print!("{}", report.markdown(""));
            for p in paths {
                println!("wrote {}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        "1" => {
            let report = paper001::run(&paper001::Paper001Options {
                seed: args.seed,
                ..paper001::Paper001Options::new(graph)
            })?;
            for p in report.write(&args.out)? {
                println!("wrote {}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        "2" => {
            let report = paper002::run(&paper002::Paper002Options {
                seed: args.seed,
                ..paper002::Paper002Options::new(graph)
            })?;
            print!("{}", report.markdown());
            for p in report.write(&args.out)? {
                println!("wrote {}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        _ => bail!("--paper {paper}: accepted values are 000, 001 and 002"),
    }
}
