//! `deftgrip fleet --zenoh ENDPOINT`: every cell whose bridge a station reaches, one line each —
//! its graph, phase and pick under way, the picks placed / failed / damaged so far (judged from
//! the world's ground truth by the same [`Judge`] as `deftgrip run`), faults, the budget state,
//! what its bridge dropped, and when it was last heard.
//!
//! [`Fleet`] takes what a [`Station`] receives and renders the table; the command feeds it and
//! redraws it every second, or once after `--snapshot-s`.

use std::collections::{BTreeMap, BTreeSet};
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::Result;
use bridge::wire::{Info, Status};
use shm_types::{
    ActuatorState, BudgetViolation, GripCommand, GripDecision, Heartbeat, Message, PhaseEvent,
    ProcessState, SlipState, ViolationKind, WorldTruth, service,
};

use crate::job::{self, Judge};
use crate::remote::{self, CellClock, Incoming, Station};

/// A budget miss counts as "now" for this long, ns.
const RECENT_NS: u64 = 10_000_000_000;
/// A cell unheard of for this long is marked as such.
const SILENT: Duration = Duration::from_secs(3);

/// `deftgrip fleet` options.
#[derive(Debug, clap::Args)]
pub struct FleetArgs {
    /// The zenoh router (or listening bridge) the cells' bridges reach, e.g. tcp/127.0.0.1:7447.
    #[arg(long)]
    pub zenoh: String,
    /// Only this cell.
    #[arg(long)]
    pub cell: Option<String>,
    /// Watch this many seconds, print the table once and exit.
    #[arg(long)]
    pub snapshot_s: Option<f64>,
}

/// What a station knows of one cell.
#[derive(Debug)]
struct CellView {
    graph: Option<String>,
    judge: Option<Judge>,
    clock: CellClock,
    phase: Option<String>,
    last_seen: Instant,
    violations: u64,
    budget_misses: u64,
    last_miss_ns: Option<u64>,
    /// Process ids whose last heartbeat said Faulted.
    faulted: BTreeSet<u32>,
    /// Times a process went Faulted.
    faulted_count: u64,
    status: Option<Status>,
    info_asked: Option<Instant>,
}

impl CellView {
    fn new(now: Instant) -> Self {
        CellView {
            graph: None,
            judge: None,
            clock: CellClock::default(),
            phase: None,
            last_seen: now,
            violations: 0,
            budget_misses: 0,
            last_miss_ns: None,
            faulted: BTreeSet::new(),
            faulted_count: 0,
            status: None,
            info_asked: None,
        }
    }
}

/// Every cell seen.
#[derive(Debug, Default)]
pub struct Fleet {
    cells: BTreeMap<String, CellView>,
}

impl Fleet {
    /// The cell's info: its graph, from which the judge is built. Messages of the cell before
    /// it are counted for its phase and faults, not for its picks.
    pub fn info(&mut self, info: &Info, now: Instant) {
        let view = self
            .cells
            .entry(info.cell.clone())
            .or_insert_with(|| CellView::new(now));
        view.graph = Some(info.graph.clone());
        if view.judge.is_none() {
            match remote::graph_of(info) {
                Ok(graph) if job::applies_to(&graph) => {
                    match Judge::new(&graph, job::object_names(&graph), 0) {
                        Ok(j) => view.judge = Some(j),
                        Err(e) => eprintln!("deftgrip fleet: cell \"{}\": {e:#}", info.cell),
                    }
                }
                Ok(_) => {}
                Err(e) => eprintln!("deftgrip fleet: {e:#}"),
            }
        }
    }

    /// Cells heard from whose info has not been asked for since `every`.
    pub fn wanting_info(&mut self, now: Instant, every: Duration) -> Vec<String> {
        let mut out = Vec::new();
        for (name, v) in &mut self.cells {
            if v.judge.is_none() && v.info_asked.is_none_or(|t| now.duration_since(t) >= every) {
                v.info_asked = Some(now);
                out.push(name.clone());
            }
        }
        out
    }

    /// Something a station received.
    pub fn take(&mut self, incoming: &Incoming, now: Instant) {
        let view = self
            .cells
            .entry(incoming.cell().to_string())
            .or_insert_with(|| CellView::new(now));
        view.last_seen = now;
        view.clock.saw_incoming(incoming);
        let (topic, meta, msg) = match incoming {
            Incoming::Status { status, .. } => {
                view.status = Some(*status);
                // Between transitions, the bridge's status says the phase.
                if view.phase.is_none()
                    && let Ok(p) = shm_types::Phase::try_from(status.phase)
                {
                    view.phase = Some(p.name().to_string());
                }
                return;
            }
            Incoming::Frame { .. } => return,
            Incoming::Message {
                topic, meta, msg, ..
            } => (topic, meta, msg),
        };
        if let Some(p) = PhaseEvent::unwrap(msg)
            && let Ok(to) = shm_types::Phase::try_from(p.to)
        {
            view.phase = Some(to.name().to_string());
        }
        if let Some(h) = Heartbeat::unwrap(msg) {
            let faulted = h.state == ProcessState::Faulted.code();
            if faulted && view.faulted.insert(h.stamp.source) {
                view.faulted_count += 1;
            } else if !faulted {
                view.faulted.remove(&h.stamp.source);
            }
        }
        if let Some(v) = BudgetViolation::unwrap(msg) {
            view.violations += 1;
            if matches!(
                ViolationKind::try_from(v.kind),
                Ok(ViolationKind::Chain | ViolationKind::Hop | ViolationKind::Deadline)
            ) {
                view.budget_misses += 1;
                view.last_miss_ns = Some(v.stamp.publish_ns.max(meta.received_ns));
            }
        }
        let Some(j) = view.judge.as_mut() else {
            return;
        };
        if *topic == service::WORLD_TRUTH {
            if let Some(t) = WorldTruth::unwrap(msg) {
                j.truth(&t);
            }
        } else if *topic == service::GRIP_COMMAND {
            if let Some(g) = GripCommand::unwrap(msg) {
                j.grip(&g);
            }
        } else if *topic == service::ACTUATOR_STATE {
            if let Some(a) = ActuatorState::unwrap(msg) {
                j.actuator(&a);
            }
        } else if *topic == service::SLIP_STATE {
            if let Some(s) = SlipState::unwrap(msg) {
                j.slip(&s);
            }
        } else if *topic == service::GRIP_DECISION {
            if let Some(d) = GripDecision::unwrap(msg) {
                j.decision(&d);
            }
        } else if *topic == service::PHASE
            && let Some(p) = PhaseEvent::unwrap(msg)
        {
            j.phase(&p);
        }
        // The console lines are `deftgrip run`'s; the fleet shows the table.
        let _ = j.take_progress();
    }

    /// The table at station time `now` (`now_ns` on the station's CLOCK_MONOTONIC).
    pub fn render(&self, now: Instant, now_ns: u64) -> String {
        let mut s = String::from(
            "| cell | graph | phase | pick under way | placed | failed | damaged | faults | budget | bridge dropped | last seen |\n\
             |---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for (name, v) in &self.cells {
            let (placed, failed, damaged, pick) = match &v.judge {
                Some(j) => {
                    let placed = j.rows.iter().filter(|r| r.success && !r.damaged).count();
                    let damaged = j.rows.iter().filter(|r| r.damaged).count();
                    let failed = j.rows.len() - placed - damaged;
                    let pick = j.current().map_or_else(|| "–".to_string(), |(n, _)| n);
                    (
                        placed.to_string(),
                        failed.to_string(),
                        damaged.to_string(),
                        pick,
                    )
                }
                None => ("?".into(), "?".into(), "?".into(), "?".into()),
            };
            let recent = v.last_miss_ns.is_some_and(|at| {
                v.clock
                    .cell_ns(now_ns)
                    .is_some_and(|cell_now| cell_now.saturating_sub(at) < RECENT_NS)
            });
            let budget = match (v.budget_misses, recent) {
                (0, _) => "ok".to_string(),
                (n, true) => format!("MISSING ({n} misses)"),
                (n, false) => format!("ok now ({n} misses)"),
            };
            let faults = if v.faulted.is_empty() {
                (v.violations + v.faulted_count).to_string()
            } else {
                format!(
                    "{} ({} faulted now)",
                    v.violations + v.faulted_count,
                    v.faulted.len()
                )
            };
            let ago = now.duration_since(v.last_seen);
            let seen = if ago >= SILENT {
                format!("{:.0} s ago (silent)", ago.as_secs_f64())
            } else {
                format!("{:.1} s ago", ago.as_secs_f64())
            };
            s += &format!(
                "| {name} | {} | {} | {pick} | {placed} | {failed} | {damaged} | {faults} | {budget} | {} | {seen} |\n",
                v.graph.as_deref().unwrap_or("?"),
                v.phase.as_deref().unwrap_or("–"),
                v.status
                    .map_or_else(|| "?".to_string(), |st| st.dropped.to_string()),
            );
        }
        if self.cells.is_empty() {
            s += "\nno cell heard from yet\n";
        }
        s
    }
}

/// `deftgrip fleet`.
pub fn command(args: &FleetArgs) -> Result<()> {
    let mut station = Station::open(&args.zenoh, args.cell.as_deref())?;
    let mut fleet = Fleet::default();
    let start = Instant::now();
    for info in station
        .infos(args.cell.as_deref(), remote::INFO_TIMEOUT)?
        .values()
    {
        fleet.info(info, start);
    }
    let until = args
        .snapshot_s
        .map(|s| start + Duration::from_secs_f64(s.max(0.0)));
    let tty = std::io::stdout().is_terminal() && until.is_none();
    let mut drawn = start;
    loop {
        if runtime::cycle::termination_requested() || until.is_some_and(|u| Instant::now() >= u) {
            break;
        }
        if let Some(incoming) = station.recv(Duration::from_millis(50))? {
            fleet.take(&incoming, Instant::now());
        }
        let now = Instant::now();
        for cell in fleet.wanting_info(now, Duration::from_secs(2)) {
            for info in station
                .infos(Some(&cell), Duration::from_millis(500))?
                .values()
            {
                fleet.info(info, now);
            }
        }
        if until.is_none() && now.duration_since(drawn) >= Duration::from_secs(1) {
            drawn = now;
            if tty {
                print!("\x1b[2J\x1b[H");
            }
            println!("{}", fleet.render(now, runtime::monotonic_ns()));
        }
    }
    print!("{}", fleet.render(Instant::now(), runtime::monotonic_ns()));
    if station.refused > 0 {
        println!("refused samples: {}", station.refused);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use bridge::wire::{self, StampJson};
    use bytemuck::Zeroable;
    use shm_types::{Phase, Stamp};

    const GRAPH: &str = include_str!("../graphs/sim-cell.toml");

    fn info() -> Info {
        Info {
            v: wire::VERSION,
            cell: "line-1".into(),
            graph: "sim-cell".into(),
            prefix: "l1".into(),
            graph_file: "launch/graphs/sim-cell.toml".into(),
            graph_toml: GRAPH.into(),
            topics: Vec::new(),
            frames: None,
            remote_ctl: false,
            pid: 1,
        }
    }

    fn incoming<T: Message>(topic: service::Topic, msg: T, at_ns: u64) -> Incoming {
        let stamp = *msg.stamp();
        Incoming::Message {
            cell: "line-1".into(),
            topic,
            meta: wire::MetaIn {
                v: wire::VERSION,
                type_name: T::TYPE_NAME.into(),
                stamp: StampJson::from(&stamp),
                received_ns: at_ns,
                sent_ns: at_ns,
            },
            msg: msg.wrap(),
            local_ns: at_ns,
        }
    }

    fn phase(from: Phase, to: Phase, at_ns: u64) -> Incoming {
        let mut p = PhaseEvent::zeroed();
        p.from = from.code();
        p.to = to.code();
        p.stamp = Stamp::captured_at(at_ns);
        p.stamp.publish_ns = at_ns;
        incoming(service::PHASE, p, at_ns)
    }

    fn truth(flags: u32, at_ns: u64) -> Incoming {
        let mut t = WorldTruth::zeroed();
        t.flags = flags;
        t.object_id = 0;
        t.force_n = [1.0, 1.0];
        t.stamp = Stamp::captured_at(at_ns);
        incoming(service::WORLD_TRUTH, t, at_ns)
    }

    fn row<'a>(table: &'a str, cell: &str) -> &'a str {
        table
            .lines()
            .find(|l| l.starts_with(&format!("| {cell} |")))
            .unwrap_or_else(|| panic!("no row for {cell} in\n{table}"))
    }

    #[test]
    fn a_held_pick_counts_placed_a_dropped_one_failed_a_late_chain_shows() {
        let now = Instant::now();
        let mut f = Fleet::default();
        f.info(&info(), now);
        let ms = 1_000_000u64;
        // Pick 1: lifted, reaches the place pose, released: placed.
        f.take(&phase(Phase::Idle, Phase::Approach, ms), now);
        f.take(&truth(WorldTruth::HELD, 2 * ms), now);
        f.take(&phase(Phase::Transport, Phase::Place, 3 * ms), now);
        f.take(&phase(Phase::Release, Phase::Idle, 4 * ms), now);
        // Pick 2: dropped before the place pose: failed.
        f.take(&phase(Phase::Idle, Phase::Approach, 5 * ms), now);
        f.take(&truth(WorldTruth::HELD, 6 * ms), now);
        f.take(&truth(WorldTruth::DROPPED, 7 * ms), now);
        f.take(&phase(Phase::Transport, Phase::Failed, 8 * ms), now);
        // Pick 3 under way; a chain budget missed.
        f.take(&phase(Phase::Idle, Phase::Approach, 9 * ms), now);
        let mut v = BudgetViolation::zeroed();
        v.kind = ViolationKind::Chain.code();
        v.stamp = Stamp::captured_at(9 * ms);
        v.stamp.publish_ns = 9 * ms;
        f.take(&incoming(service::VIOLATION, v, 9 * ms), now);
        let table = f.render(now, 10 * ms);
        let r = row(&table, "line-1");
        let cols: Vec<&str> = r.split('|').map(str::trim).collect();
        assert_eq!(cols[2], "sim-cell", "{r}");
        assert_eq!(cols[3], Phase::Approach.name(), "{r}");
        assert_eq!((cols[5], cols[6], cols[7]), ("1", "1", "0"), "{r}");
        assert_eq!(cols[8], "1", "{r}");
        assert!(cols[9].starts_with("MISSING (1"), "{r}");
        // Ten seconds on (cell clock), the miss is history.
        let later = f.render(now, 10 * ms + RECENT_NS);
        assert!(
            row(&later, "line-1").contains("ok now (1 misses)"),
            "{later}"
        );
    }

    #[test]
    fn a_cell_without_info_is_listed_with_what_is_known() {
        let now = Instant::now();
        let mut f = Fleet::default();
        let mut other = phase(Phase::Idle, Phase::Grasp, 1);
        if let Incoming::Message { cell, .. } = &mut other {
            *cell = "line-2".into();
        }
        f.take(&other, now);
        let table = f.render(now, 1);
        let r = row(&table, "line-2");
        assert!(
            r.contains(Phase::Grasp.name()) && r.contains("| ? |"),
            "{r}"
        );
        assert_eq!(f.wanting_info(now, Duration::from_secs(2)), vec!["line-2"]);
        assert!(f.wanting_info(now, Duration::from_secs(2)).is_empty());
    }
}
