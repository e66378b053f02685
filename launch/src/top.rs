//! `deftgrip top`: a live terminal view of a running graph, attached read-only (subscribers
//! only, like `deftgrip echo`): the processes (state, pid, CPU, restarts, deadline misses), the
//! rate of every topic, hop and chain latency percentiles against their budgets (measured from
//! the stamps with the supervisor's plan, [`crate::stamps`]), the current phase and grip force,
//! and recent faults (`supervisor/violation` and the run folder's `events.jsonl`).
//!
//! [`Model`] holds the state and takes messages one by one; [`render`] draws a model into any
//! ratatui frame. The live loop ([`command`]) feeds the model from iceoryx2 and `/proc` and draws
//! it into the terminal; tests feed it by hand and draw into a `TestBackend`.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use crossterm::event::{self, Event as TermEvent, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::Frame;
use ratatui::backend::TestBackend;
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Cell, Paragraph, Row, Table};
use runtime::graph::Graph;
use runtime::spawn::cpu_ticks;
use runtime::{Input, Node, monotonic_ns};
use serde::Deserialize;
use shm_types::service::{self, Topic};
use shm_types::{
    ActuatorState, BudgetViolation, Health, Heartbeat, Phase, PhaseEvent, ProcessState, SlipState,
    Stamp, ViolationKind,
};
use supervisor::Plan;

use crate::stamps::{self, Latencies, StampSource};

/// Window over which topic rates are computed, nanoseconds.
const RATE_WINDOW_NS: u64 = 2_000_000_000;
/// Fault lines kept.
const FAULTS: usize = 100;
/// Clock ticks per second of `/proc/<pid>/stat` times: the kernel reports them in USER_HZ,
/// which is 100 on every architecture Linux exposes to user space.
const USER_HZ: f64 = 100.0;

/// `deftgrip top` options.
#[derive(Debug, clap::Args)]
pub struct TopArgs {
    /// Graph file (for its prefix, processes, hops and chains).
    #[arg(long, default_value = "launch/graphs/sim-cell.toml")]
    pub graph: PathBuf,
    /// Run folder whose events.jsonl lists the faults (default: the newest runs/*-<graph name>
    /// folder without a summary.json, i.e. a run still going on).
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Watch this many seconds, print one screen as text and exit (no terminal needed).
    #[arg(long)]
    pub snapshot_s: Option<f64>,
    /// Width and height of the printed screen, characters.
    #[arg(long, num_args = 2, value_names = ["COLS", "ROWS"], default_values_t = [160, 48])]
    pub size: Vec<u16>,
    /// Watch a cell on another machine through its zenoh bridge: the router (or listening
    /// bridge) to reach, e.g. tcp/10.0.0.5:7447. The graph comes from the cell's bridge; rates
    /// and latencies are of the topics the bridge carries; CPU use is not known remotely.
    #[arg(long)]
    pub zenoh: Option<String>,
    /// The cell to watch with --zenoh (needed when several answer).
    #[arg(long)]
    pub cell: Option<String>,
}

/// One process as `top` sees it.
#[derive(Debug, Clone)]
struct ProcessView {
    name: String,
    kind: String,
    id: u32,
    pid: Option<u32>,
    state: Option<ProcessState>,
    last_beat_ns: Option<u64>,
    /// Pid changes seen in heartbeats (a restarted process beats with a new pid).
    pid_changes: u32,
    /// Restarts the supervisor logged (`recovered` lines with a restart time).
    logged_restarts: u32,
    /// Last event of the supervisor that ended the process (exited, died, hung, gave up), with
    /// its time.
    ended: Option<(String, u64)>,
    cpu_percent: Option<f64>,
    deadline_misses: u64,
    rejected: u64,
}

impl ProcessView {
    fn restarts(&self) -> u32 {
        self.pid_changes.max(self.logged_restarts)
    }
}

/// Messages per second of one topic, from the publishers' sequence numbers (so a reader that
/// only sees the newest frame still counts every frame sent).
#[derive(Debug, Clone, Default)]
struct Rate {
    /// (publish_ns, messages sent since the previous one seen).
    window: VecDeque<(u64, u64)>,
    /// Last (source, epoch, seq) per publisher.
    last: Vec<(u32, u32, u64)>,
    total: u64,
}

impl Rate {
    fn take(&mut self, stamp: &Stamp) {
        let sent = match self
            .last
            .iter_mut()
            .find(|(s, e, _)| *s == stamp.source && *e == stamp.epoch)
        {
            Some(last) => {
                let n = stamp.seq.saturating_sub(last.2).max(1);
                last.2 = last.2.max(stamp.seq);
                n
            }
            None => {
                self.last.push((stamp.source, stamp.epoch, stamp.seq));
                1
            }
        };
        self.total += sent;
        self.window.push_back((stamp.publish_ns, sent));
    }

    fn per_s(&mut self, now_ns: u64) -> f64 {
        while self
            .window
            .front()
            .is_some_and(|&(t, _)| t + RATE_WINDOW_NS < now_ns)
        {
            self.window.pop_front();
        }
        let n: u64 = self.window.iter().map(|w| w.1).sum();
        n as f64 / (RATE_WINDOW_NS as f64 * 1e-9)
    }
}

/// One line of the faults panel.
#[derive(Debug, Clone, PartialEq)]
struct Fault {
    /// What makes two faults the same kind: the violation's kind and subject, or the event's
    /// kind, what and process.
    key: String,
    at_ns: u64,
    /// The newest one's text.
    text: String,
    count: u32,
}

/// One line of the supervisor's events.jsonl (the fields `top` shows).
#[derive(Debug, Deserialize)]
struct EventLine {
    kind: String,
    what: String,
    #[serde(default)]
    process: Option<String>,
    #[serde(default)]
    detail: String,
    #[serde(default)]
    detected_ns: u64,
    #[serde(default)]
    reaction: String,
    #[serde(default)]
    restart_ms: Option<f64>,
}

/// The state of `top`: everything it knows about the graph, fed message by message.
#[derive(Debug)]
pub struct Model {
    graph: String,
    prefix: String,
    started_ns: u64,
    stall_ns: u64,
    processes: Vec<ProcessView>,
    topics: Vec<(Topic, Rate)>,
    latencies: Latencies,
    phase: Option<(Phase, u32, u64)>,
    applied_n: Option<f32>,
    slip: Option<(f32, f32)>,
    faults: VecDeque<Fault>,
}

impl Model {
    /// An empty model of `graph`, started at `now_ns`.
    pub fn new(graph: &Graph, now_ns: u64) -> Result<Self> {
        let plan = Plan::new(graph)?;
        let processes = plan
            .processes
            .iter()
            .map(|p| ProcessView {
                name: p.name.clone(),
                kind: p.kind.clone(),
                id: p.id,
                pid: None,
                state: None,
                last_beat_ns: None,
                pid_changes: 0,
                logged_restarts: 0,
                ended: None,
                cpu_percent: None,
                deadline_misses: 0,
                rejected: 0,
            })
            .collect();
        Ok(Model {
            graph: graph.name.clone(),
            prefix: graph.prefix.clone(),
            started_ns: now_ns,
            stall_ns: plan.settings.stall_ms * 1_000_000,
            processes,
            topics: plan.topics.iter().map(|&t| (t, Rate::default())).collect(),
            latencies: Latencies::new(&plan, stamps::RING),
            phase: None,
            applied_n: None,
            slip: None,
            faults: VecDeque::new(),
        })
    }

    /// Topics whose stamps `top` reads: every output of the graph, heartbeat and health.
    pub fn topics(&self) -> Vec<Topic> {
        self.topics.iter().map(|(t, _)| *t).collect()
    }

    /// A message of `topic` with this stamp: counts for its rate, ends hops and chains.
    #[cfg(test)]
    pub fn message(&mut self, topic: &Topic, stamp: &Stamp) {
        self.messages(&[(*topic, *stamp)]);
    }

    /// Messages read together: every origin is remembered before any latency is measured,
    /// and they are measured in the order they were published, as the supervisor does — so a
    /// hop's end read from its topic before its start is read from another still matches.
    pub fn messages(&mut self, batch: &[(Topic, Stamp)]) {
        let mut known: Vec<(usize, Stamp)> = Vec::with_capacity(batch.len());
        for (topic, stamp) in batch {
            if let Some(i) = self.topics.iter().position(|(t, _)| t == topic) {
                self.topics[i].1.take(stamp);
                self.latencies.remember(i, stamp);
                known.push((i, *stamp));
            }
        }
        known.sort_by_key(|(_, s)| s.publish_ns);
        let mut out = Vec::new();
        for (i, stamp) in &known {
            self.latencies.measure(*i, stamp, &mut out);
        }
    }

    fn process_mut(&mut self, id: u32) -> Option<&mut ProcessView> {
        self.processes.iter_mut().find(|p| p.id == id)
    }

    /// A heartbeat: state, pid (a new pid is a restart), liveness.
    pub fn heartbeat(&mut self, hb: &Heartbeat) {
        if let Some(p) = self.process_mut(hb.stamp.source) {
            if p.pid.is_some_and(|pid| pid != hb.pid) {
                p.pid_changes += 1;
            }
            p.pid = Some(hb.pid);
            p.state = ProcessState::try_from(hb.state).ok();
            p.last_beat_ns = Some(hb.stamp.publish_ns);
        }
    }

    /// A health report: deadline misses and rejected inputs so far.
    pub fn health(&mut self, h: &Health) {
        if let Some(p) = self.process_mut(h.stamp.source) {
            p.deadline_misses = h.deadline_misses;
            p.rejected = h.rejected.iter().map(|&r| u64::from(r)).sum();
        }
    }

    /// The CPU use of process `name` over the last sampling period, percent of one core.
    pub fn cpu(&mut self, name: &str, percent: f64) {
        if let Some(p) = self.processes.iter_mut().find(|p| p.name == name) {
            p.cpu_percent = Some(percent);
        }
    }

    /// A phase transition of the phase machine.
    pub fn phase(&mut self, e: &PhaseEvent) {
        if let Ok(to) = Phase::try_from(e.to) {
            self.phase = Some((to, e.attempt, e.stamp.publish_ns));
        }
    }

    /// What the actuator applied.
    pub fn actuator(&mut self, a: &ActuatorState) {
        self.applied_n = Some(a.force_n);
    }

    /// The slip regulator's state.
    pub fn slip(&mut self, s: &SlipState) {
        self.slip = Some((s.beta, s.setpoint_n));
    }

    /// Records a fault; one of a kind seen before moves to the front with its count.
    fn fault(&mut self, key: String, at_ns: u64, text: String) {
        let count = match self.faults.iter().position(|f| f.key == key) {
            Some(i) => self.faults.remove(i).map_or(1, |f| f.count + 1),
            None => 1,
        };
        if self.faults.len() == FAULTS {
            self.faults.pop_front();
        }
        self.faults.push_back(Fault {
            key,
            at_ns,
            text,
            count,
        });
    }

    /// A budget violation the supervisor published.
    pub fn violation(&mut self, v: &BudgetViolation) {
        let plan = self.latencies.plan();
        let ms = |ns: u64| ns as f64 / 1e6;
        let process = |id: u32| {
            plan.by_id(id)
                .map_or_else(|| format!("node {id}"), |i| plan.processes[i].name.clone())
        };
        let text = match ViolationKind::try_from(v.kind) {
            Ok(ViolationKind::Chain) => format!(
                "chain \"{}\" over budget: {:.2} ms > {:.2} ms",
                plan.chains
                    .get(v.subject as usize)
                    .map_or("?", |c| c.name.as_str()),
                ms(v.latency_ns),
                ms(v.budget_ns)
            ),
            Ok(ViolationKind::Hop) => format!(
                "hop {} over budget: {:.2} ms > {:.2} ms",
                plan.hops
                    .get(v.subject as usize)
                    .map_or("?", |h| h.name.as_str()),
                ms(v.latency_ns),
                ms(v.budget_ns)
            ),
            Ok(ViolationKind::StateAge) => format!(
                "state re-published from an old input, {}: {:.2} ms > {:.2} ms",
                plan.hops
                    .get(v.subject as usize)
                    .map_or("?", |h| h.name.as_str()),
                ms(v.latency_ns),
                ms(v.budget_ns)
            ),
            Ok(ViolationKind::Deadline) => format!("{} missed its deadline", process(v.subject)),
            Ok(ViolationKind::Liveness) => format!("{} stopped beating", process(v.subject)),
            Err(_) => format!("violation of unknown kind {}", v.kind),
        };
        self.fault(
            format!("violation {} {}", v.kind, v.subject),
            v.stamp.publish_ns,
            text,
        );
    }

    /// One line of the supervisor's `events.jsonl`; lines that are not JSON are skipped.
    pub fn event_line(&mut self, line: &str) {
        let Ok(e) = serde_json::from_str::<EventLine>(line) else {
            return;
        };
        if let Some(name) = &e.process
            && let Some(p) = self.processes.iter_mut().find(|p| &p.name == name)
        {
            match e.what.as_str() {
                "exited" | "died" | "hung" | "gave_up" => {
                    p.ended = Some((e.what.replace('_', " "), e.detected_ns));
                }
                _ => {}
            }
            if e.kind == "recovered" && e.restart_ms.is_some() {
                p.logged_restarts += 1;
            }
        }
        if matches!(
            e.kind.as_str(),
            "fault" | "violation" | "order" | "security"
        ) {
            let who = e
                .process
                .as_deref()
                .map_or(String::new(), |p| format!("{p}: "));
            let reaction = if e.reaction.is_empty() {
                String::new()
            } else {
                format!(" → {}", e.reaction)
            };
            // Deadline lines carry running counts; one line per process and kind is enough.
            let detail = if e.what == "deadline" {
                String::new()
            } else {
                format!(" {}", e.detail)
            };
            self.fault(
                format!("event {} {} {who}", e.kind, e.what),
                e.detected_ns,
                format!("[{}] {who}{}{detail}{reaction}", e.kind, e.what),
            );
        }
    }

    fn state_word(&self, p: &ProcessView, now_ns: u64) -> (String, Color) {
        if let Some((what, at)) = &p.ended
            && p.last_beat_ns.is_none_or(|b| b <= *at)
        {
            return (what.clone(), Color::Red);
        }
        let Some(beat) = p.last_beat_ns else {
            return ("no heartbeat".into(), Color::Yellow);
        };
        let age = now_ns.saturating_sub(beat);
        if age > self.stall_ns {
            return (format!("silent {:.1} s", age as f64 / 1e9), Color::Red);
        }
        match p.state {
            Some(ProcessState::Running) => ("running".into(), Color::Green),
            Some(s) => (s.name().to_lowercase(), Color::Yellow),
            None => ("unknown state".into(), Color::Yellow),
        }
    }
}

fn header(model: &Model, now_ns: u64) -> Paragraph<'static> {
    let up = now_ns.saturating_sub(model.started_ns) as f64 / 1e9;
    let phase = model
        .phase
        .map_or("phase: –".to_string(), |(p, attempt, at)| {
            format!(
                "phase: {} (attempt {attempt}, {:.1} s)",
                p.name(),
                now_ns.saturating_sub(at) as f64 / 1e9
            )
        });
    let grip = model.applied_n.map_or("grip: –".to_string(), |f| {
        format!("grip applied {f:.2} N per finger ({:.2} N total)", f * 2.0)
    });
    let slip = model.slip.map_or(String::new(), |(beta, fg)| {
        format!(" · slip regulator β {beta:.3}, F_G {fg:.2} N")
    });
    Paragraph::new(vec![
        Line::from(format!(
            "graph \"{}\" · prefix \"{}\" · watching {up:.1} s · q quits",
            model.graph, model.prefix
        )),
        Line::from(format!("{phase} · {grip}{slip}")),
    ])
    .block(Block::bordered().title(" deftgrip top "))
}

fn ms(us: f64) -> String {
    format!("{:.2}", us / 1e3)
}

/// Draws `model` as it is at `now_ns` into `frame`.
pub fn render(frame: &mut Frame, model: &mut Model, now_ns: u64) {
    // Hops that nothing flowed through (an input that never carries the output's origin) are
    // left out; their number goes into the title.
    let (hops, idle): (Vec<_>, Vec<_>) = model
        .latencies
        .hops()
        .into_iter()
        .partition(|h| h.count > 0);
    let chains = model.latencies.chains();
    let upper = model.processes.len().max(model.topics.len()) as u16 + 3;
    let lat_rows = (hops.len() + chains.len()) as u16 + 3;
    let [head, upper_area, lat_area, fault_area] = Layout::vertical([
        Constraint::Length(4),
        Constraint::Length(upper),
        Constraint::Length(lat_rows),
        Constraint::Min(4),
    ])
    .areas(frame.area());
    frame.render_widget(header(model, now_ns), head);
    let [proc_area, topic_area] =
        Layout::horizontal([Constraint::Percentage(58), Constraint::Percentage(42)])
            .areas(upper_area);

    let bold = Style::new().add_modifier(Modifier::BOLD);
    let rows: Vec<Row> = model
        .processes
        .iter()
        .map(|p| {
            let (state, color) = model.state_word(p, now_ns);
            let restarts = p.restarts();
            Row::new(vec![
                Cell::from(p.name.clone()),
                Cell::from(p.kind.clone()),
                Cell::from(state).style(Style::new().fg(color)),
                Cell::from(p.pid.map_or("–".into(), |x| x.to_string())),
                Cell::from(p.cpu_percent.map_or("–".into(), |c| format!("{c:.1}"))),
                Cell::from(restarts.to_string()).style(if restarts > 0 {
                    Style::new().fg(Color::Yellow).add_modifier(Modifier::BOLD)
                } else {
                    Style::new()
                }),
                Cell::from(p.deadline_misses.to_string()),
                Cell::from(p.rejected.to_string()),
            ])
        })
        .collect();
    let table = Table::new(
        rows,
        [
            Constraint::Length(12),
            Constraint::Length(16),
            Constraint::Length(14),
            Constraint::Length(8),
            Constraint::Length(6),
            Constraint::Length(8),
            Constraint::Length(9),
            Constraint::Length(8),
        ],
    )
    .header(
        Row::new(vec![
            "process", "kind", "state", "pid", "CPU %", "restarts", "dl miss", "rejected",
        ])
        .style(bold),
    )
    .block(Block::bordered().title(" processes "));
    frame.render_widget(table, proc_area);

    let rows: Vec<Row> = model
        .topics
        .iter_mut()
        .map(|(t, r)| {
            let rate = r.per_s(now_ns);
            Row::new(vec![
                Cell::from(t.name),
                Cell::from(format!("{rate:.1}")),
                Cell::from(r.total.to_string()),
            ])
            .style(if rate == 0.0 {
                Style::new().fg(Color::DarkGray)
            } else {
                Style::new()
            })
        })
        .collect();
    let table = Table::new(
        rows,
        [
            Constraint::Length(22),
            Constraint::Length(10),
            Constraint::Length(10),
        ],
    )
    .header(Row::new(vec!["topic", "msg/s", "messages"]).style(bold))
    .block(Block::bordered().title(" topics "));
    frame.render_widget(table, topic_area);

    let rows: Vec<Row> = chains
        .iter()
        .map(|c| ("chain", c))
        .chain(hops.iter().map(|h| ("hop", h)))
        .map(|(kind, p)| {
            let late = p.misses > 0 || p.budget_us.is_some_and(|b| p.p99_us > b);
            Row::new(vec![
                Cell::from(kind),
                Cell::from(p.name.clone()),
                Cell::from(p.count.to_string()),
                Cell::from(ms(p.p50_us)),
                Cell::from(ms(p.p99_us)),
                Cell::from(ms(p.p999_us)),
                Cell::from(ms(p.max_us)),
                Cell::from(p.budget_us.map_or("–".into(), ms)),
                Cell::from(p.misses.to_string()),
            ])
            .style(if late {
                Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
            } else {
                Style::new()
            })
        })
        .collect();
    let table = Table::new(
        rows,
        [
            Constraint::Length(6),
            Constraint::Min(40),
            Constraint::Length(8),
            Constraint::Length(9),
            Constraint::Length(9),
            Constraint::Length(9),
            Constraint::Length(9),
            Constraint::Length(10),
            Constraint::Length(7),
        ],
    )
    .header(
        Row::new(vec![
            "",
            "hop / chain",
            "n",
            "p50 ms",
            "p99 ms",
            "p99.9 ms",
            "max ms",
            "budget ms",
            "misses",
        ])
        .style(bold),
    )
    .block(Block::bordered().title(format!(
        " latency from the stamps (red: over budget; {} hops without samples not shown) ",
        idle.len()
    )));
    frame.render_widget(table, lat_area);

    let room = fault_area.height.saturating_sub(2) as usize;
    let lines: Vec<Line> = model
        .faults
        .iter()
        .rev()
        .take(room)
        .map(|f| {
            let ago = now_ns.saturating_sub(f.at_ns) as f64 / 1e9;
            let times = if f.count > 1 {
                format!(" (×{})", f.count)
            } else {
                String::new()
            };
            Line::from(format!("{ago:>6.1} s ago  {}{times}", f.text))
        })
        .collect();
    let faults = if lines.is_empty() {
        Paragraph::new("none")
    } else {
        Paragraph::new(lines)
    };
    frame.render_widget(
        faults.block(Block::bordered().title(" recent faults (newest first) ")),
        fault_area,
    );
}

/// The screen of a `TestBackend` as text, one line per row, trailing blanks removed.
pub fn screen_text(backend: &TestBackend) -> String {
    let buffer = backend.buffer();
    let area = buffer.area;
    let mut out = String::new();
    for y in area.top()..area.bottom() {
        let mut line = String::new();
        for x in area.left()..area.right() {
            line.push_str(buffer[(x, y)].symbol());
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

/// Follows a growing `events.jsonl`.
#[derive(Debug)]
struct EventsTail {
    path: PathBuf,
    offset: u64,
}

impl EventsTail {
    fn lines(&mut self) -> Vec<String> {
        let Ok(mut file) = std::fs::File::open(&self.path) else {
            return Vec::new();
        };
        if file.seek(SeekFrom::Start(self.offset)).is_err() {
            return Vec::new();
        }
        let mut out = Vec::new();
        let mut reader = BufReader::new(file);
        let mut line = String::new();
        while let Ok(n) = reader.read_line(&mut line) {
            // Only complete lines: a line being written is read at the next call.
            if n == 0 || !line.ends_with('\n') {
                break;
            }
            self.offset += n as u64;
            out.push(std::mem::take(&mut line));
        }
        out
    }
}

/// The run folder of a run of `graph` still going on: the newest `runs/*-<graph name>` with an
/// events.jsonl and no summary.json yet.
fn running_run_dir(graph: &Graph) -> Option<PathBuf> {
    let suffix = format!("-{}", graph.name);
    let mut dirs: Vec<PathBuf> = std::fs::read_dir("runs")
        .ok()?
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().ends_with(&suffix))
                && p.join("events.jsonl").is_file()
                && !p.join("summary.json").exists()
        })
        .collect();
    dirs.sort();
    dirs.pop()
}

/// The read-only subscribers that feed a [`Model`].
struct Tap {
    _node: Node,
    stamps: Vec<(Topic, Box<dyn StampSource>)>,
    heartbeat: Input<Heartbeat>,
    health: Input<Health>,
    violation: Input<BudgetViolation>,
    phase: Option<Input<PhaseEvent>>,
    actuator: Option<Input<ActuatorState>>,
    slip: Option<Input<SlipState>>,
    events: Option<EventsTail>,
    cpu: Vec<(String, u32, u64, Instant)>,
    last_cpu: Instant,
    scratch: Vec<Stamp>,
}

impl Tap {
    fn open(graph: &Graph, model: &Model, run_dir: Option<&Path>) -> Result<Self> {
        let node = Node::open(&graph.prefix, "deftgrip-top", 998)
            .with_context(|| format!("attaching to graph \"{}\"", graph.prefix))?;
        let publishes = |t: Topic| !graph.publishers_of(&t).is_empty();
        let typed = [
            service::HEARTBEAT,
            service::HEALTH,
            service::PHASE,
            service::ACTUATOR_STATE,
            service::SLIP_STATE,
        ];
        let mut stamps = Vec::new();
        for t in model.topics() {
            if !typed.contains(&t) {
                stamps.push((t, stamps::open(&node, t)?));
            }
        }
        let optional = |t: Topic| publishes(t).then_some(t);
        let events = run_dir
            .map(Path::to_path_buf)
            .or_else(|| running_run_dir(graph))
            .map(|d| EventsTail {
                path: d.join("events.jsonl"),
                offset: 0,
            });
        Ok(Tap {
            heartbeat: Input::new(&node, service::HEARTBEAT, None)?,
            health: Input::new(&node, service::HEALTH, None)?,
            violation: Input::new(&node, service::VIOLATION, None)?,
            phase: optional(service::PHASE)
                .map(|t| Input::new(&node, t, None))
                .transpose()?,
            actuator: optional(service::ACTUATOR_STATE)
                .map(|t| Input::new(&node, t, None))
                .transpose()?,
            slip: optional(service::SLIP_STATE)
                .map(|t| Input::new(&node, t, None))
                .transpose()?,
            _node: node,
            stamps,
            events,
            cpu: Vec::new(),
            last_cpu: Instant::now(),
            scratch: Vec::new(),
        })
    }

    /// Feeds everything that arrived into `model`; samples CPU use every [`CPU_EVERY`].
    fn poll(&mut self, model: &mut Model) -> Result<()> {
        let now = monotonic_ns();
        let mut batch: Vec<(Topic, Stamp)> = Vec::new();
        for (topic, source) in &mut self.stamps {
            self.scratch.clear();
            source.drain(now, &mut self.scratch)?;
            batch.extend(self.scratch.iter().map(|s| (*topic, *s)));
        }
        while let Some(h) = self.heartbeat.receive(now)? {
            batch.push((service::HEARTBEAT, h.stamp));
            model.heartbeat(&h);
        }
        while let Some(h) = self.health.receive(now)? {
            batch.push((service::HEALTH, h.stamp));
            model.health(&h);
        }
        while let Some(v) = self.violation.receive(now)? {
            model.violation(&v);
        }
        if let Some(input) = &self.phase {
            while let Some(p) = input.receive(now)? {
                batch.push((service::PHASE, p.stamp));
                model.phase(&p);
            }
        }
        if let Some(input) = &self.actuator {
            while let Some(a) = input.receive(now)? {
                batch.push((service::ACTUATOR_STATE, a.stamp));
                model.actuator(&a);
            }
        }
        if let Some(input) = &self.slip {
            while let Some(s) = input.receive(now)? {
                batch.push((service::SLIP_STATE, s.stamp));
                model.slip(&s);
            }
        }
        model.messages(&batch);
        if let Some(tail) = &mut self.events {
            for line in tail.lines() {
                model.event_line(&line);
            }
        }
        if self.last_cpu.elapsed() >= CPU_EVERY {
            self.last_cpu = Instant::now();
            self.sample_cpu(model);
        }
        Ok(())
    }

    fn sample_cpu(&mut self, model: &mut Model) {
        let now = Instant::now();
        let pids: Vec<(String, u32)> = model
            .processes
            .iter()
            .filter_map(|p| p.pid.map(|pid| (p.name.clone(), pid)))
            .collect();
        for (name, pid) in pids {
            let Some(ticks) = cpu_ticks(pid) else {
                continue;
            };
            match self.cpu.iter_mut().find(|c| c.0 == name) {
                Some(c) if c.1 == pid => {
                    let dt = now.duration_since(c.3).as_secs_f64();
                    if dt > 0.0 {
                        let used = ticks.saturating_sub(c.2) as f64 / USER_HZ;
                        model.cpu(&name, 100.0 * used / dt);
                    }
                    (c.2, c.3) = (ticks, now);
                }
                Some(c) => *c = (name, pid, ticks, now),
                None => self.cpu.push((name, pid, ticks, now)),
            }
        }
    }
}

/// Where a [`Model`]'s messages come from: the graph's shared memory on this machine, or a
/// cell's zenoh bridge.
trait Feed {
    /// Feeds everything that arrived into `model`.
    fn poll(&mut self, model: &mut Model) -> Result<()>;
    /// The cell's CLOCK_MONOTONIC now.
    fn now_ns(&self) -> u64;
}

impl Feed for Tap {
    fn poll(&mut self, model: &mut Model) -> Result<()> {
        Tap::poll(self, model)
    }

    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

/// A cell seen through its zenoh bridge.
struct RemoteTap {
    station: crate::remote::Station,
    cell: String,
    clock: crate::remote::CellClock,
}

/// Messages taken from the station in one poll at most.
const REMOTE_BATCH: usize = 20_000;

impl RemoteTap {
    /// Attaches to `cell` (or the only cell) through `endpoint`; returns its graph too.
    fn open(endpoint: &str, cell: Option<&str>) -> Result<(Self, Graph)> {
        use crate::remote::{INFO_TIMEOUT, Station, graph_of};
        let station = Station::open(endpoint, cell)?;
        let infos = station.infos(cell, INFO_TIMEOUT)?;
        let info = match (cell, infos.len()) {
            (_, 1) => infos.into_values().next().expect("one info"),
            (Some(c), _) => anyhow::bail!(
                "cell \"{c}\" did not answer on {endpoint} within {:.0} s (is its bridge running, and linked to that router?)",
                INFO_TIMEOUT.as_secs_f64()
            ),
            (None, 0) => anyhow::bail!(
                "no cell answered on {endpoint} within {:.0} s (is a bridge running, and linked to that router?)",
                INFO_TIMEOUT.as_secs_f64()
            ),
            (None, _) => anyhow::bail!(
                "{} cells answer on {endpoint}: {}; choose one with --cell",
                infos.len(),
                infos.keys().cloned().collect::<Vec<_>>().join(", ")
            ),
        };
        let graph = graph_of(&info)?;
        let mut tap = RemoteTap {
            station,
            cell: info.cell.clone(),
            clock: crate::remote::CellClock::default(),
        };
        // The first message sets the clock offset before the model starts.
        let until = Instant::now() + INFO_TIMEOUT;
        while tap.clock.cell_ns(0).is_none() && Instant::now() < until {
            if let Some(i) = tap.station.recv(Duration::from_millis(100))? {
                tap.clock.saw_incoming(&i);
            }
        }
        Ok((tap, graph))
    }
}

impl Feed for RemoteTap {
    fn poll(&mut self, model: &mut Model) -> Result<()> {
        use crate::remote::Incoming;
        use shm_types::Message;
        let mut batch: Vec<(Topic, Stamp)> = Vec::new();
        for _ in 0..REMOTE_BATCH {
            let Some(i) = self.station.recv(Duration::ZERO)? else {
                break;
            };
            if i.cell() != self.cell {
                continue;
            }
            self.clock.saw_incoming(&i);
            match &i {
                Incoming::Message {
                    topic, meta, msg, ..
                } => {
                    let stamp = Stamp::from(meta.stamp);
                    if let Some(v) = BudgetViolation::unwrap(msg) {
                        model.violation(&v);
                        continue;
                    }
                    batch.push((*topic, stamp));
                    if let Some(h) = Heartbeat::unwrap(msg) {
                        model.heartbeat(&h);
                    } else if let Some(h) = Health::unwrap(msg) {
                        model.health(&h);
                    } else if let Some(p) = PhaseEvent::unwrap(msg) {
                        model.phase(&p);
                    } else if let Some(a) = ActuatorState::unwrap(msg) {
                        model.actuator(&a);
                    } else if let Some(s) = SlipState::unwrap(msg) {
                        model.slip(&s);
                    }
                }
                Incoming::Frame { topic, meta, .. } => {
                    batch.push((*topic, Stamp::from(meta.stamp)));
                }
                Incoming::Status { .. } => {}
            }
        }
        model.messages(&batch);
        Ok(())
    }

    fn now_ns(&self) -> u64 {
        self.clock.cell_ns(monotonic_ns()).unwrap_or(0)
    }
}

/// CPU use is sampled this often (the first sample only sets the baseline).
const CPU_EVERY: Duration = Duration::from_millis(500);
/// Inputs are read this often; the screen is drawn every [`DRAW_EVERY`].
const POLL: Duration = Duration::from_millis(20);
const DRAW_EVERY: Duration = Duration::from_millis(250);

/// `deftgrip top`.
pub fn command(args: &TopArgs) -> Result<()> {
    if let Some(endpoint) = &args.zenoh {
        let (mut tap, graph) = RemoteTap::open(endpoint, args.cell.as_deref())?;
        let mut model = Model::new(&graph, tap.now_ns())?;
        return watch(args, &mut tap, &mut model);
    }
    if args.cell.is_some() {
        anyhow::bail!("--cell goes with --zenoh (a cell seen through its bridge)");
    }
    let graph = Graph::load(&args.graph)?;
    let mut model = Model::new(&graph, monotonic_ns())?;
    let mut tap = Tap::open(&graph, &model, args.run_dir.as_deref())?;
    watch(args, &mut tap, &mut model)
}

/// Feeds `model` from `feed` and draws it: live in the terminal, or once after
/// `--snapshot-s`.
fn watch(args: &TopArgs, tap: &mut dyn Feed, model: &mut Model) -> Result<()> {
    if let Some(seconds) = args.snapshot_s {
        let until = Instant::now() + Duration::from_secs_f64(seconds.max(0.0));
        while Instant::now() < until {
            tap.poll(model)?;
            std::thread::sleep(POLL);
        }
        let (cols, rows) = (args.size[0], args.size[1]);
        let mut terminal = ratatui::Terminal::new(TestBackend::new(cols, rows))?;
        terminal.draw(|f| render(f, model, tap.now_ns()))?;
        print!("{}", screen_text(terminal.backend()));
        return Ok(());
    }
    let mut terminal = ratatui::try_init().context("opening the terminal")?;
    let result = (|| -> Result<()> {
        let mut drawn: Option<Instant> = None;
        loop {
            tap.poll(model)?;
            if drawn.is_none_or(|d| d.elapsed() >= DRAW_EVERY) {
                terminal.draw(|f| render(f, model, tap.now_ns()))?;
                drawn = Some(Instant::now());
            }
            if event::poll(POLL)?
                && let TermEvent::Key(k) = event::read()?
                && k.kind == KeyEventKind::Press
                && (matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)
                    || (k.code == KeyCode::Char('c')
                        && k.modifiers.contains(KeyModifiers::CONTROL)))
            {
                return Ok(());
            }
        }
    })();
    ratatui::restore();
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;
    use ratatui::Terminal;
    use ratatui::layout::Rect;

    /// The size a test draws at: room for every hop of the simulated cell.
    const TEST_AREA: Rect = Rect::new(0, 0, 160, 100);

    /// A cell like the simulated one, without the world: vision beside the slip path, the
    /// slip response chain with an 80 ms budget, stall_ms 600.
    const CELL: &str = r#"
[graph]
name = "cell"
prefix = "topcell"

[[process]]
name = "supervisor"
kind = "supervisor"
outputs = ["supervisor/violation", "supervisor/order"]
[process.params]
stall_ms = 600

[[process]]
name = "camera"
kind = "camera"
period = "33 ms"
deadline = "10 ms"
outputs = ["camera/frame"]

[[process]]
name = "vision"
kind = "vision"
trigger = "camera/frame"
deadline = "30 ms"
outputs = ["vision/indexes"]
[[process.input]]
service = "camera/frame"

[[process]]
name = "tactile"
kind = "tactile"
period = "10 ms"
deadline = "2 ms"
outputs = ["tactile/sample"]

[[process]]
name = "slip"
kind = "slip"
trigger = "tactile/sample"
deadline = "2 ms"
outputs = ["slip/state"]
[[process.input]]
service = "tactile/sample"

[[process]]
name = "grasp"
kind = "grasp"
trigger = "slip/state"
deadline = "5 ms"
outputs = ["grasp/grip_command", "grasp/phase"]
[[process.input]]
service = "slip/state"
[[process.input]]
service = "vision/indexes"

[[process]]
name = "actuator"
kind = "actuator"
trigger = "grasp/grip_command"
deadline = "5 ms"
outputs = ["actuator/state"]
[[process.input]]
service = "grasp/grip_command"

[[chain]]
name = "slip response"
from = "tactile/sample"
to = "actuator/state"
budget = "80 ms"
on_miss = "warn"
"#;

    fn graph() -> Graph {
        Graph::parse(Path::new("cell.toml"), CELL, None, 2).unwrap()
    }

    fn stamp(source: u32, epoch: u32, seq: u64, origin_ns: u64, publish_ns: u64) -> Stamp {
        Stamp {
            seq,
            origin_ns,
            publish_ns,
            source,
            epoch,
        }
    }

    fn beat(source: u32, pid: u32, seq: u64, at_ns: u64) -> Heartbeat {
        Heartbeat {
            stamp: stamp(source, pid, seq, at_ns, at_ns),
            loop_count: seq,
            pid,
            state: ProcessState::Running.code(),
        }
    }

    fn draw(model: &mut Model, now_ns: u64) -> Terminal<TestBackend> {
        let mut t = Terminal::new(TestBackend::new(TEST_AREA.width, TEST_AREA.height)).unwrap();
        t.draw(|f| render(f, model, now_ns)).unwrap();
        t
    }

    /// The row of the screen that contains `needle`, and its index.
    fn row_with(t: &Terminal<TestBackend>, needle: &str) -> (u16, String) {
        let text = screen_text(t.backend());
        let (y, line) = text
            .lines()
            .enumerate()
            .find(|(_, l)| l.contains(needle))
            .unwrap_or_else(|| panic!("no row with {needle:?} in\n{text}"));
        (y as u16, line.replace('│', " "))
    }

    #[test]
    fn the_process_table_shows_states_restarts_and_a_budget_miss_in_red() {
        let g = graph();
        let id = |name: &str| g.processes.iter().position(|p| p.name == name).unwrap() as u32;
        let t0 = 1_000_000_000_000;
        let mut m = Model::new(&g, t0).unwrap();
        // Every process but vision beats at 10 Hz for a second; slip is restarted (new pid)
        // after 0.5 s; the camera's last beat is 1 s old at the end (stall_ms is 600, so it
        // shows as silent).
        for k in 0..10u64 {
            let at = t0 + k * 100_000_000;
            for p in &g.processes {
                if matches!(p.kind.as_str(), "supervisor" | "vision") {
                    continue;
                }
                if p.name == "camera" && k > 0 {
                    continue;
                }
                let pid = if p.name == "slip" && k >= 5 {
                    4001
                } else {
                    3000 + id(&p.name)
                };
                m.heartbeat(&beat(id(&p.name), pid, k + 1, at));
            }
        }
        m.cpu("tactile", 12.5);
        m.event_line(
            r#"{"id":7,"kind":"fault","what":"died","process":"slip","detail":"killed by signal 9","at_ns":1,"detected_ns":1000500000000,"detected_wall":"","reaction":"restart in 100 ms"}"#,
        );
        m.event_line(
            r#"{"id":8,"kind":"recovered","what":"recovered","process":"slip","detail":"restarted as pid 4001: first heartbeat","at_ns":1,"detected_ns":1000600000000,"detected_wall":"","reaction":"","restart_ms":98.5}"#,
        );
        // The slip response chain (tactile/sample → actuator/state, 80 ms budget): one sample
        // in 5 ms, one in 120 ms.
        let (tactile, actuator) = (id("tactile"), id("actuator"));
        m.message(&service::TACTILE_SAMPLE, &stamp(tactile, 1, 1, t0, t0));
        m.message(
            &service::ACTUATOR_STATE,
            &stamp(actuator, 1, 1, t0, t0 + 5_000_000),
        );
        m.message(
            &service::TACTILE_SAMPLE,
            &stamp(tactile, 1, 2, t0 + 10, t0 + 10),
        );
        m.message(
            &service::ACTUATOR_STATE,
            &stamp(actuator, 1, 2, t0 + 10, t0 + 120_000_000),
        );
        // slip/state 1 ms after the first sample: the hop tactile/sample → slip → slip/state
        // takes 1 ms, within slip's 2 ms deadline.
        m.message(
            &service::SLIP_STATE,
            &stamp(id("slip"), 4001, 1, t0, t0 + 1_000_000),
        );
        let mut v = BudgetViolation::zeroed();
        v.kind = ViolationKind::Chain.code();
        v.latency_ns = 120_000_000;
        v.budget_ns = 80_000_000;
        v.stamp.publish_ns = t0 + 120_000_000;
        m.violation(&v);
        let mut a = ActuatorState::zeroed();
        a.force_n = 1.5;
        m.actuator(&a);

        let t = draw(&mut m, t0 + 1_000_000_000);
        let text = screen_text(t.backend());
        for p in g.processes.iter().filter(|p| p.kind != "supervisor") {
            assert!(text.contains(&p.name), "{} missing\n{text}", p.name);
        }
        let (_, tactile_row) = row_with(&t, "tactile      tactile");
        assert!(tactile_row.contains("running"), "{tactile_row}");
        assert!(
            tactile_row.contains(&(3000 + tactile).to_string()),
            "{tactile_row}"
        );
        assert!(tactile_row.contains("12.5"), "{tactile_row}");
        let (_, slip_row) = row_with(&t, "slip         slip");
        assert!(slip_row.contains("running"), "{slip_row}");
        assert!(slip_row.contains("4001"), "{slip_row}");
        // One restart: the pid change and the supervisor's recovered line are the same one.
        let cols: Vec<&str> = slip_row.split_whitespace().collect();
        assert_eq!(cols[3..6], ["4001", "–", "1"], "{slip_row}");
        let (_, camera_row) = row_with(&t, "camera       camera");
        assert!(camera_row.contains("silent 1.0 s"), "{camera_row}");
        let (_, vision_row) = row_with(&t, "vision       vision");
        assert!(vision_row.contains("no heartbeat"), "{vision_row}");
        assert!(
            text.contains("grip applied 1.50 N per finger (3.00 N total)"),
            "{text}"
        );
        assert!(text.contains("slip: died killed by signal 9"), "{text}");
        assert!(
            text.contains("chain \"slip response\" over budget: 120.00 ms > 80.00 ms"),
            "{text}"
        );

        // The chain row: two samples, one miss, drawn in red; a hop within budget is not red.
        let (y, chain_row) = row_with(&t, "chain  slip response");
        let cols: Vec<&str> = chain_row.split_whitespace().collect();
        assert_eq!(cols[cols.len() - 2..], ["80.00", "1"], "{chain_row}");
        let cell = &t.backend().buffer()[(10, y)];
        assert_eq!(cell.fg, Color::Red, "{chain_row}");
        assert!(cell.modifier.contains(Modifier::BOLD));
        let (y, hop_row) = row_with(&t, "hop    tactile/sample → slip → slip/state");
        let cols: Vec<&str> = hop_row.split_whitespace().collect();
        assert_eq!(cols[cols.len() - 2..], ["2.00", "0"], "{hop_row}");
        assert_eq!(t.backend().buffer()[(10, y)].fg, Color::Reset, "{hop_row}");
        // Hops without samples are left out.
        assert!(!text.contains("hop    grasp/grip_command"), "{text}");
        // The slip state cell is green, the camera's red, the restart count highlighted.
        let (y, _) = row_with(&t, "slip         slip");
        let line: String = (0..TEST_AREA.width)
            .map(|x| t.backend().buffer()[(x, y)].symbol().to_string())
            .collect();
        let x = line.find("running").unwrap() as u16;
        assert_eq!(t.backend().buffer()[(x, y)].fg, Color::Green);
    }

    #[test]
    fn topic_rates_count_what_publishers_sent_not_what_was_read() {
        let g = graph();
        let t0 = 5_000_000_000;
        let mut m = Model::new(&g, t0).unwrap();
        // The camera sends 30 frames a second; a reader that sees every third frame still
        // counts 30 a second from the sequence numbers.
        for k in 0..20u64 {
            let at = t0 + k * 100_000_000;
            m.message(&service::CAMERA_FRAME, &stamp(2, 1, 1 + 3 * k, at, at));
        }
        let now = t0 + 1_900_000_000;
        let i = m
            .topics
            .iter()
            .position(|(t, _)| *t == service::CAMERA_FRAME)
            .unwrap();
        // 1 + 19 × 3 = 58 frames within the 2 s window: 29 per second.
        assert!((m.topics[i].1.per_s(now) - 29.0).abs() < 1e-9);
        assert_eq!(m.topics[i].1.total, 58);
    }
}
