//! The graph file: which processes run, with which backend, CPU, priority, period or trigger,
//! the `max_age` of each input, and the end-to-end budgets of chains. `docs/graph-file.md`
//! documents the format; [`Graph::load`] parses and validates it and every error names the file,
//! the line, the key and what would be accepted.
//!
//! A graph file is input that may come from anywhere: [`LIMITS`] bounds its size and its
//! counts, names that end up in paths and service names follow [`crate::names`], and every
//! check runs in time linear in the file.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fmt;
use std::io::Read;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;
use serde::de::DeserializeOwned;
use shm_types::service::{self, Topic};
use toml::Spanned;

use crate::duration::parse_duration;
use crate::names::{self, NAME_RULE, SERVICE_RULE, shown};

/// Bounds of a graph file. A real cell has a dozen processes with a few inputs each in a file
/// of about 15 kB; a file beyond any of these is refused before (size) or right after (counts)
/// it is parsed, so no graph file can make `deftgrip check` or a process spend more than
/// milliseconds on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest file, bytes.
    pub file_bytes: usize,
    /// Most `[[process]]` entries.
    pub processes: usize,
    /// Most `[[process.input]]` entries of one process.
    pub inputs: usize,
    /// Most `outputs` of one process, and most `feeds` of one input.
    pub outputs: usize,
    /// Most `[[chain]]` entries.
    pub chains: usize,
}

/// The bounds every graph file is read with (`docs/graph-file.md`, "Limits").
pub const LIMITS: Limits = Limits {
    file_bytes: 1 << 20,
    processes: 256,
    inputs: 64,
    outputs: 64,
    chains: 256,
};

/// Process kinds a graph may name; kind `k` runs the binary `deftgrip-k`.
pub const KINDS: &[&str] = &[
    "supervisor",
    "world",
    "camera",
    "tactile",
    "vision",
    "slip",
    "grasp",
    "actuator",
    "arm",
    "fake-mg400",
    "fake-ur",
    "recorder",
    "live",
    "bridge",
    "smoke-producer",
    "smoke-consumer",
];

/// What to do when a chain breaks its budget or a process misses a deadline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OnMiss {
    /// Count it in the report.
    #[default]
    Count,
    /// Count it and log a warning.
    Warn,
    /// Count it, log it, and order the safe state.
    SafeState,
}

/// A validated graph.
#[derive(Debug, Clone)]
pub struct Graph {
    /// File it was read from.
    pub path: PathBuf,
    /// `[graph] name`.
    pub name: String,
    /// Isolation prefix of every service and shared-memory file of this graph.
    pub prefix: String,
    /// Fail instead of warn when the OS refuses a realtime request.
    pub require_rt: bool,
    /// Ask for `mlockall` in every process.
    pub lock_memory: bool,
    /// Processes in file order; a process's index is its node id in every [`shm_types::Stamp`].
    pub processes: Vec<ProcessSpec>,
    /// End-to-end budgets.
    pub chains: Vec<ChainSpec>,
    source: String,
}

/// One process of the graph.
#[derive(Debug, Clone)]
pub struct ProcessSpec {
    /// Unique name in the graph.
    pub name: String,
    /// One of [`KINDS`].
    pub kind: String,
    /// Backend for edge processes (`sim`, `serial`, `device`, …), empty when it has none.
    pub backend: String,
    /// CPU to pin the loop thread to.
    pub cpu: Option<usize>,
    /// SCHED_FIFO priority 1–99 to ask for.
    pub priority: Option<i32>,
    /// How the loop is released.
    pub release: Release,
    /// Completion deadline after each release; defaults to the period.
    pub deadline: Option<Duration>,
    /// Services it publishes.
    pub outputs: Vec<Topic>,
    /// Services it reads, with their maximum age.
    pub inputs: Vec<InputSpec>,
    /// 1-based line of the entry's `[[process]]` header in the file.
    pub line: usize,
    /// Kind-specific settings, read by the process itself with [`Graph::params`].
    params: toml::Table,
    params_span: Range<usize>,
}

/// How a process loop is released.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Release {
    /// Every `period`.
    Periodic(Duration),
    /// Whenever a message arrives on this input.
    Trigger(Topic),
    /// By its own events (supervisor, recorder).
    Free,
}

/// An input of a process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputSpec {
    /// Service read.
    pub topic: Topic,
    /// Messages older than this are rejected and counted.
    pub max_age: Option<Duration>,
    /// Budget of a re-published state derived from this input (a servo state sent every cycle,
    /// a held grip): when the process publishes an output that carries an origin it already
    /// published, the newest message of this input must be at most this old. `None`: measured,
    /// not budgeted.
    pub state_age: Option<Duration>,
    /// The outputs this input can cause (the hops measured from it); `None`: every output.
    pub feeds: Option<Vec<Topic>>,
}

impl InputSpec {
    /// `true` when a message of this input can cause one of `out`.
    pub fn feeds(&self, out: &Topic) -> bool {
        self.feeds.as_ref().is_none_or(|f| f.contains(out))
    }
}

/// An end-to-end latency budget, from the origin stamp of `from` to the publish time of `to`.
#[derive(Debug, Clone)]
pub struct ChainSpec {
    /// Name used in reports.
    pub name: String,
    /// Service where the measured data originates.
    pub from: Topic,
    /// Service whose messages end the chain.
    pub to: Topic,
    /// Largest allowed latency.
    pub budget: Duration,
    /// Reaction to a miss.
    pub on_miss: OnMiss,
}

/// What went wrong in a graph or config file, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError {
    /// The file.
    pub path: PathBuf,
    /// 1-based line, 0 when unknown.
    pub line: usize,
    /// 1-based column, 0 when unknown.
    pub column: usize,
    /// Dotted key, e.g. `process[1].input[0].max_age`.
    pub key: String,
    /// What is wrong and what would be accepted.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if self.line > 0 {
            write!(f, ":{}:{}", self.line, self.column)?;
        }
        if !self.key.is_empty() {
            write!(f, ": {}", self.key)?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for ConfigError {}

/// What is wrong with one key of a `[process.params]` table: its path below the table
/// (`safety.crush_guard_n`), and what is wrong and what is accepted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid {
    /// Path below `[process.params]`; empty for the table as a whole.
    pub key: String,
    /// What is wrong and what is accepted.
    pub message: String,
}

impl Invalid {
    /// An error about `key`.
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        Invalid {
            key: key.into(),
            message: message.into(),
        }
    }
}

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.key.is_empty() {
            write!(f, "{}", self.message)
        } else {
            write!(f, "{}: {}", self.key, self.message)
        }
    }
}

impl std::error::Error for Invalid {}

/// A `[process.params]` type that checks what its fields' types cannot say: ranges, relations
/// between keys, and what its entry (backend, period) needs. Read through
/// [`Graph::checked_params`].
pub trait Validate {
    /// `Ok` when the params can run as `entry`; otherwise the first key that is wrong.
    fn validate_params(&self, entry: &ProcessSpec) -> Result<(), Invalid>;
}

/// Line and column (1-based) of byte `offset` in `source`.
pub fn line_col(source: &str, offset: usize) -> (usize, usize) {
    let before = &source[..offset.min(source.len())];
    let line = before.matches('\n').count() + 1;
    let column = before.chars().rev().take_while(|&c| c != '\n').count() + 1;
    (line, column)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    graph: RawGraph,
    #[serde(default)]
    process: Vec<Spanned<RawProcess>>,
    #[serde(default)]
    chain: Vec<RawChain>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGraph {
    name: Spanned<String>,
    prefix: Spanned<String>,
    #[serde(default)]
    require_rt: bool,
    #[serde(default)]
    lock_memory: bool,
    #[serde(default)]
    #[allow(dead_code)]
    description: String,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProcess {
    name: Spanned<String>,
    kind: Spanned<String>,
    #[serde(default)]
    backend: Option<Spanned<String>>,
    cpu: Option<Spanned<i64>>,
    priority: Option<Spanned<i64>>,
    period: Option<Spanned<String>>,
    trigger: Option<Spanned<String>>,
    deadline: Option<Spanned<String>>,
    #[serde(default)]
    outputs: Vec<Spanned<String>>,
    #[serde(default)]
    input: Vec<RawInput>,
    /// Not `Spanned`: a params table that exists only through a sub-table header
    /// (`[process.params.safety]` with no `[process.params]`) has no span of its own, and toml
    /// refuses to read it as one. Where the table is written is found in the source instead.
    #[serde(default)]
    params: Option<toml::Table>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInput {
    service: Spanned<String>,
    max_age: Option<Spanned<String>>,
    state_age: Option<Spanned<String>>,
    feeds: Option<Vec<Spanned<String>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawChain {
    name: Spanned<String>,
    from: Spanned<String>,
    to: Spanned<String>,
    budget: Spanned<String>,
    #[serde(default)]
    on_miss: OnMiss,
}

/// Environment variable that overrides the graph's prefix, so parallel tests and a second cell
/// on the same PC never see each other's services.
pub const PREFIX_ENV: &str = "DEFTGRIP_PREFIX";

/// Where the params of the `[[process]]` entry at `entry` start: its first `[process.params…]`
/// header (`[process.params]` or a sub-table's) before the next entry, which may come after
/// its `[[process.input]]` tables (outside the entry's own span); the entry itself when there
/// is none (inline `params = { … }`).
fn params_header(source: &str, entry: Range<usize>) -> Range<usize> {
    let rest = source.get(entry.start..).unwrap_or("");
    let next = ["\n[[process]]", "\n[[chain]]"]
        .iter()
        .filter_map(|h| rest.get(1..).and_then(|r| r.find(h)).map(|i| i + 1))
        .min()
        .unwrap_or(rest.len());
    let region = &rest[..next];
    let start = region
        .match_indices("[process.params")
        .map(|(i, _)| i)
        .find(|&i| i == 0 || region[..i].ends_with('\n'))
        .map_or(entry.start, |i| entry.start + i);
    start..entry.start + next
}

struct Ctx<'a> {
    path: &'a Path,
    source: &'a str,
    /// Byte offset of the start of every line after the first, built once: the line of an
    /// offset is a binary search, so locating every entry stays linear in the file.
    line_starts: Vec<usize>,
}

impl<'a> Ctx<'a> {
    fn new(path: &'a Path, source: &'a str) -> Self {
        let line_starts = source
            .bytes()
            .enumerate()
            .filter(|&(_, b)| b == b'\n')
            .map(|(i, _)| i + 1)
            .collect();
        Ctx {
            path,
            source,
            line_starts,
        }
    }

    /// 1-based line of byte `offset`.
    fn line(&self, offset: usize) -> usize {
        self.line_starts.partition_point(|&start| start <= offset) + 1
    }

    fn err(
        &self,
        span: Option<Range<usize>>,
        key: impl Into<String>,
        message: impl Into<String>,
    ) -> ConfigError {
        let (line, column) = span.map_or((0, 0), |s| line_col(self.source, s.start));
        ConfigError {
            path: self.path.to_path_buf(),
            line,
            column,
            key: key.into(),
            message: message.into(),
        }
    }

    fn topic(&self, s: &Spanned<String>, key: String) -> Result<Topic, ConfigError> {
        let name = s.get_ref();
        let known = || {
            service::ALL
                .iter()
                .map(|t| t.name)
                .collect::<Vec<_>>()
                .join(", ")
        };
        if !names::valid_service_name(name) {
            return Err(self.err(
                Some(s.span()),
                key,
                format!(
                    "{} is not a service name: a service name is {SERVICE_RULE}; known services: {}",
                    shown(name),
                    known()
                ),
            ));
        }
        service::find(name).ok_or_else(|| {
            self.err(
                Some(s.span()),
                key,
                format!(
                    "unknown service {}; known services: {}",
                    shown(name),
                    known()
                ),
            )
        })
    }

    fn duration(&self, s: &Spanned<String>, key: String) -> Result<Duration, ConfigError> {
        parse_duration(s.get_ref()).map_err(|m| self.err(Some(s.span()), key, m))
    }

    /// A duration that must be longer than zero: `what` says what it bounds.
    fn positive(
        &self,
        s: &Spanned<String>,
        key: String,
        what: &str,
    ) -> Result<Duration, ConfigError> {
        let d = self.duration(s, key.clone())?;
        if d.is_zero() {
            return Err(self.err(
                Some(s.span()),
                key,
                format!(
                    "{} is zero, so {what}; give a duration above zero, e.g. \"50 ms\"",
                    shown(s.get_ref())
                ),
            ));
        }
        Ok(d)
    }
}

/// The message of a file above the size bound.
fn too_large(size: &str, bound: usize) -> String {
    format!(
        "the file has {size} bytes, above the {bound} bytes a graph file may have (docs/graph-file.md, \"Limits\"; a real cell's graph has about 15 kB)"
    )
}

/// Reads at most `bound` bytes of `path` as UTF-8 text; a larger file (or a device that never
/// ends) is refused without reading more than `bound + 1` bytes.
pub fn read_bounded(path: &Path, bound: usize) -> Result<String, ConfigError> {
    let err = |message: String| ConfigError {
        path: path.to_path_buf(),
        line: 0,
        column: 0,
        key: String::new(),
        message,
    };
    let file =
        std::fs::File::open(path).map_err(|e| err(format!("cannot read the graph file: {e}")))?;
    // A regular file says its size; a pipe or a device is read up to one byte past the bound.
    if let Ok(meta) = file.metadata()
        && meta.is_file()
        && meta.len() > bound as u64
    {
        return Err(err(too_large(&meta.len().to_string(), bound)));
    }
    let mut bytes = Vec::new();
    file.take(bound as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| err(format!("cannot read the graph file: {e}")))?;
    if bytes.len() > bound {
        return Err(err(too_large(&format!("more than {bound}"), bound)));
    }
    String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let text = String::from_utf8_lossy(&e.as_bytes()[..valid]);
        let (line, column) = line_col(&text, valid);
        ConfigError {
            line,
            column,
            ..err("the graph file is not UTF-8 text (TOML is UTF-8)".into())
        }
    })
}

impl Graph {
    /// The counts of `raw` against `limits`, before anything else is looked at.
    fn check_counts(cx: &Ctx<'_>, raw: &RawFile, limits: &Limits) -> Result<(), ConfigError> {
        let over = |span: Option<Range<usize>>, key: String, what: &str, n: usize, bound: usize| {
            Err(cx.err(
                span,
                key,
                format!(
                    "{n} {what}, above the {bound} a graph file may have (docs/graph-file.md, \"Limits\")"
                ),
            ))
        };
        if raw.process.len() > limits.processes {
            let span = raw.process.get(limits.processes).map(Spanned::span);
            return over(
                span,
                "process".into(),
                "processes",
                raw.process.len(),
                limits.processes,
            );
        }
        if raw.chain.len() > limits.chains {
            let span = Some(raw.chain[limits.chains].name.span());
            return over(
                span,
                "chain".into(),
                "chains",
                raw.chain.len(),
                limits.chains,
            );
        }
        for (i, sp) in raw.process.iter().enumerate() {
            let rp = sp.get_ref();
            if rp.outputs.len() > limits.outputs {
                let span = Some(rp.outputs[limits.outputs].span());
                return over(
                    span,
                    format!("process[{i}].outputs"),
                    "outputs",
                    rp.outputs.len(),
                    limits.outputs,
                );
            }
            if rp.input.len() > limits.inputs {
                let span = Some(rp.input[limits.inputs].service.span());
                return over(
                    span,
                    format!("process[{i}].input"),
                    "inputs",
                    rp.input.len(),
                    limits.inputs,
                );
            }
            for (j, inp) in rp.input.iter().enumerate() {
                if let Some(feeds) = &inp.feeds
                    && feeds.len() > limits.outputs
                {
                    let span = Some(feeds[limits.outputs].span());
                    return over(
                        span,
                        format!("process[{i}].input[{j}].feeds"),
                        "feeds",
                        feeds.len(),
                        limits.outputs,
                    );
                }
            }
        }
        Ok(())
    }

    /// Reads, parses and validates a graph file. The prefix is taken from [`PREFIX_ENV`] when
    /// set, else from the file.
    pub fn load(path: &Path) -> Result<Graph, ConfigError> {
        let source = read_bounded(path, LIMITS.file_bytes)?;
        let env_prefix = std::env::var(PREFIX_ENV).ok();
        Self::parse(path, &source, env_prefix.as_deref(), available_cpus())
    }

    /// Parses and validates `source` as if read from `path`, for a machine with `cpus` CPUs,
    /// within [`LIMITS`].
    pub fn parse(
        path: &Path,
        source: &str,
        prefix_override: Option<&str>,
        cpus: usize,
    ) -> Result<Graph, ConfigError> {
        Self::parse_within(path, source, prefix_override, cpus, &LIMITS)
    }

    /// [`Graph::parse`] within other bounds than [`LIMITS`] (tests of the checks' cost on
    /// graphs larger than a file may be).
    pub fn parse_within(
        path: &Path,
        source: &str,
        prefix_override: Option<&str>,
        cpus: usize,
        limits: &Limits,
    ) -> Result<Graph, ConfigError> {
        let cx = Ctx::new(path, source);
        if source.len() > limits.file_bytes {
            return Err(cx.err(
                None,
                "",
                too_large(&source.len().to_string(), limits.file_bytes),
            ));
        }
        let raw: RawFile = parse_toml(path, source)?;
        Self::check_counts(&cx, &raw, limits)?;

        let name = raw.graph.name.get_ref();
        if !names::valid_name(name) {
            return Err(cx.err(
                Some(raw.graph.name.span()),
                "graph.name",
                format!(
                    "graph name {} is not accepted: use {NAME_RULE} (it names the run folder)",
                    shown(name)
                ),
            ));
        }
        let prefix = match prefix_override {
            Some(p) if !service::valid_prefix(p) => {
                return Err(cx.err(None, PREFIX_ENV, format!(
                    "prefix {} from the environment is not valid: use 1–32 ASCII letters, digits, '_' or '-'",
                    shown(p)
                )));
            }
            Some(p) => p.to_string(),
            None => {
                let p = raw.graph.prefix.get_ref();
                if !service::valid_prefix(p) {
                    return Err(cx.err(
                        Some(raw.graph.prefix.span()),
                        "graph.prefix",
                        format!(
                            "prefix {} is not valid: use 1–32 ASCII letters, digits, '_' or '-'",
                            shown(p)
                        ),
                    ));
                }
                p.clone()
            }
        };

        let mut processes = Vec::with_capacity(raw.process.len());
        for (i, sp) in raw.process.iter().enumerate() {
            processes.push(Self::process(&cx, i, sp, cpus, limits)?);
        }

        // Unique names, in one pass: the first index of each name.
        let mut first: HashMap<&str, usize> = HashMap::with_capacity(raw.process.len());
        for (i, p) in raw.process.iter().enumerate() {
            let name = p.get_ref().name.get_ref();
            if let Some(&j) = first.get(name.as_str()) {
                let (line, _) = line_col(source, raw.process[j].get_ref().name.span().start);
                return Err(cx.err(
                    Some(p.get_ref().name.span()),
                    format!("process[{i}].name"),
                    format!(
                        "a second process is called {} (process[{j}], line {line}, is the first); process names must be unique",
                        shown(name)
                    ),
                ));
            }
            first.insert(name, i);
        }

        // Publishers: one per command service; every input and chain end published by someone.
        let mut publishers: BTreeMap<&str, Vec<&str>> = BTreeMap::new();
        for p in &processes {
            for t in &p.outputs {
                publishers.entry(t.name).or_default().push(&p.name);
            }
        }
        for (i, rp) in raw.process.iter().enumerate() {
            let rp = rp.get_ref();
            for (j, out) in rp.outputs.iter().enumerate() {
                let topic = processes[i].outputs[j];
                let pubs = &publishers[topic.name];
                if topic.command && pubs.len() > 1 {
                    return Err(cx.err(Some(out.span()), format!("process[{i}].outputs[{j}]"), format!(
                        "\"{}\" is a command service and admits exactly one publisher, but {} publish it: {}",
                        topic.name, pubs.len(), pubs.join(", ")
                    )));
                }
            }
            for (j, input) in rp.input.iter().enumerate() {
                let topic = processes[i].inputs[j].topic;
                if !publishers.contains_key(topic.name) {
                    return Err(cx.err(Some(input.service.span()), format!("process[{i}].input[{j}].service"),
                        format!("no process of this graph publishes \"{}\"; add it to some process's outputs or remove the input", topic.name)));
                }
            }
            if let Release::Trigger(t) = processes[i].release
                && !processes[i].inputs.iter().any(|inp| inp.topic == t)
            {
                let span = rp.trigger.as_ref().map(Spanned::span);
                return Err(cx.err(
                    span,
                    format!("process[{i}].trigger"),
                    format!(
                        "trigger \"{}\" is not one of the process's inputs; add an [[process.input]] for it",
                        t.name
                    ),
                ));
            }
        }

        let mut chains = Vec::with_capacity(raw.chain.len());
        for (i, c) in raw.chain.iter().enumerate() {
            if !names::valid_label(c.name.get_ref()) {
                return Err(cx.err(
                    Some(c.name.span()),
                    format!("chain[{i}].name"),
                    format!(
                        "chain name {} is not accepted: use 1–{} characters without control characters",
                        shown(c.name.get_ref()),
                        names::LABEL_MAX
                    ),
                ));
            }
            let from = cx.topic(&c.from, format!("chain[{i}].from"))?;
            let to = cx.topic(&c.to, format!("chain[{i}].to"))?;
            for (end, t, s) in [("from", from, &c.from), ("to", to, &c.to)] {
                if !publishers.contains_key(t.name) {
                    return Err(cx.err(Some(s.span()), format!("chain[{i}].{end}"),
                        format!("no process of this graph publishes \"{}\", so the chain can never be measured", t.name)));
                }
            }
            let budget = cx.duration(&c.budget, format!("chain[{i}].budget"))?;
            if budget.is_zero() {
                return Err(cx.err(
                    Some(c.budget.span()),
                    format!("chain[{i}].budget"),
                    "a budget must be greater than zero",
                ));
            }
            chains.push(ChainSpec {
                name: c.name.get_ref().clone(),
                from,
                to,
                budget,
                on_miss: c.on_miss,
            });
        }

        Ok(Graph {
            path: path.to_path_buf(),
            name: raw.graph.name.into_inner(),
            prefix,
            require_rt: raw.graph.require_rt,
            lock_memory: raw.graph.lock_memory,
            processes,
            chains,
            source: source.to_string(),
        })
    }

    fn process(
        cx: &Ctx<'_>,
        i: usize,
        sp: &Spanned<RawProcess>,
        cpus: usize,
        limits: &Limits,
    ) -> Result<ProcessSpec, ConfigError> {
        let rp = sp.get_ref();
        let name = rp.name.get_ref();
        if !names::valid_name(name) {
            return Err(cx.err(
                Some(rp.name.span()),
                format!("process[{i}].name"),
                format!(
                    "process name {} is not accepted: use {NAME_RULE} (it names the process's log file and its iceoryx2 node)",
                    shown(name)
                ),
            ));
        }
        let kind = rp.kind.get_ref();
        if !KINDS.contains(&kind.as_str()) {
            return Err(cx.err(
                Some(rp.kind.span()),
                format!("process[{i}].kind"),
                format!(
                    "unknown process kind {}; known kinds: {}",
                    shown(kind),
                    KINDS.join(", ")
                ),
            ));
        }
        let backend = match &rp.backend {
            None => String::new(),
            Some(b) if !names::valid_name(b.get_ref()) => {
                return Err(cx.err(
                    Some(b.span()),
                    format!("process[{i}].backend"),
                    format!(
                        "backend {} is not accepted: a backend is {NAME_RULE}, e.g. \"sim\"",
                        shown(b.get_ref())
                    ),
                ));
            }
            Some(b) => b.get_ref().clone(),
        };
        let cpu = match &rp.cpu {
            None => None,
            Some(c) if *c.get_ref() < 0 || *c.get_ref() as usize >= cpus => {
                return Err(cx.err(
                    Some(c.span()),
                    format!("process[{i}].cpu"),
                    format!(
                        "CPU {} does not exist on this machine, which has CPUs 0–{}",
                        c.get_ref(),
                        cpus.saturating_sub(1)
                    ),
                ));
            }
            Some(c) => Some(*c.get_ref() as usize),
        };
        let priority = match &rp.priority {
            None => None,
            Some(p) if !(1..=99).contains(p.get_ref()) => {
                return Err(cx.err(
                    Some(p.span()),
                    format!("process[{i}].priority"),
                    format!(
                        "SCHED_FIFO priority {} is out of range; use 1–99",
                        p.get_ref()
                    ),
                ));
            }
            Some(p) => Some(*p.get_ref() as i32),
        };
        let mut outputs = Vec::with_capacity(rp.outputs.len());
        let mut seen: HashSet<&str> = HashSet::with_capacity(limits.outputs.min(rp.outputs.len()));
        for (j, o) in rp.outputs.iter().enumerate() {
            let key = format!("process[{i}].outputs[{j}]");
            let t = cx.topic(o, key.clone())?;
            if !seen.insert(t.name) {
                return Err(cx.err(
                    Some(o.span()),
                    key,
                    format!(
                        "\"{}\" is listed twice in the outputs; list it once",
                        t.name
                    ),
                ));
            }
            outputs.push(t);
        }
        let mut inputs = Vec::with_capacity(rp.input.len());
        let mut seen: HashSet<&str> = HashSet::with_capacity(rp.input.len());
        for (j, inp) in rp.input.iter().enumerate() {
            let key = format!("process[{i}].input[{j}].service");
            let topic = cx.topic(&inp.service, key.clone())?;
            if !seen.insert(topic.name) {
                return Err(cx.err(
                    Some(inp.service.span()),
                    key,
                    format!(
                        "\"{}\" is already an input of this process; give each service one [[process.input]]",
                        topic.name
                    ),
                ));
            }
            let max_age = match &inp.max_age {
                None => None,
                Some(a) => Some(cx.positive(
                    a,
                    format!("process[{i}].input[{j}].max_age"),
                    "every message would be rejected as stale",
                )?),
            };
            let state_age = match &inp.state_age {
                None => None,
                Some(a) => Some(cx.positive(
                    a,
                    format!("process[{i}].input[{j}].state_age"),
                    "every re-published state would break its budget",
                )?),
            };
            let feeds = match &inp.feeds {
                None => None,
                Some(list) => {
                    let mut feeds = Vec::with_capacity(list.len());
                    for (k, f) in list.iter().enumerate() {
                        let key = format!("process[{i}].input[{j}].feeds[{k}]");
                        let t = cx.topic(f, key.clone())?;
                        if !outputs.contains(&t) {
                            let names: Vec<&str> = outputs.iter().map(|o| o.name).collect();
                            return Err(cx.err(
                                Some(f.span()),
                                key,
                                format!(
                                    "\"{}\" is not an output of process \"{}\"; its outputs are: {}",
                                    t.name,
                                    rp.name.get_ref(),
                                    names.join(", ")
                                ),
                            ));
                        }
                        feeds.push(t);
                    }
                    Some(feeds)
                }
            };
            inputs.push(InputSpec {
                topic,
                max_age,
                state_age,
                feeds,
            });
        }
        let release = match (&rp.period, &rp.trigger) {
            (Some(_), Some(t)) => {
                return Err(cx.err(
                    Some(t.span()),
                    format!("process[{i}]"),
                    "a process has either a period or a trigger, not both",
                ));
            }
            (Some(p), None) => {
                let d = cx.duration(p, format!("process[{i}].period"))?;
                if d < Duration::from_micros(100) {
                    return Err(cx.err(
                        Some(p.span()),
                        format!("process[{i}].period"),
                        "a period must be at least 100 us (10 kHz)",
                    ));
                }
                Release::Periodic(d)
            }
            (None, Some(t)) => Release::Trigger(cx.topic(t, format!("process[{i}].trigger"))?),
            (None, None) => Release::Free,
        };
        let deadline = match &rp.deadline {
            None => None,
            Some(d) => Some(cx.positive(
                d,
                format!("process[{i}].deadline"),
                "every step would miss it",
            )?),
        };
        let (params, params_span) = match &rp.params {
            Some(p) => (p.clone(), params_header(cx.source, sp.span())),
            None => (toml::Table::new(), sp.span()),
        };
        Ok(ProcessSpec {
            name: rp.name.get_ref().clone(),
            kind: kind.clone(),
            backend,
            cpu,
            priority,
            release,
            deadline,
            outputs,
            inputs,
            line: cx.line(sp.span().start),
            params,
            params_span,
        })
    }

    /// The process called `name`, with its node id (index in the file).
    pub fn process_named(&self, name: &str) -> Result<(u32, &ProcessSpec), ConfigError> {
        self.processes
            .iter()
            .enumerate()
            .find(|(_, p)| p.name == name)
            .map(|(i, p)| (i as u32, p))
            .ok_or_else(|| {
                let names: Vec<&str> = self.processes.iter().map(|p| p.name.as_str()).collect();
                ConfigError {
                    path: self.path.clone(),
                    line: 0,
                    column: 0,
                    key: "process".into(),
                    message: format!(
                        "no process called \"{name}\"; the graph has: {}",
                        names.join(", ")
                    ),
                }
            })
    }

    /// The `[process.params]` table of `process`, deserialized into `T`; an error names the key
    /// and the line it is on.
    pub fn params<T: DeserializeOwned>(&self, process: &ProcessSpec) -> Result<T, ConfigError> {
        let value = toml::Value::Table(process.params.clone());
        serde_path_to_error::deserialize(value).map_err(|e| {
            let key = e.path().to_string();
            self.params_error(process, &key, e.into_inner().to_string())
        })
    }

    /// [`Graph::params`], then the type's own [`Validate`] check (ranges, relations between
    /// keys, what the entry's backend and period need): the one way every reader of a params
    /// table — the process, `deftgrip check`, the virtual cell — accepts or refuses it, with
    /// the same located message.
    pub fn checked_params<T: DeserializeOwned + Validate>(
        &self,
        process: &ProcessSpec,
    ) -> Result<T, ConfigError> {
        let params: T = self.params(process)?;
        params
            .validate_params(process)
            .map_err(|e| self.params_error(process, &e.key, e.message))?;
        Ok(params)
    }

    /// An error about `key` (a path below `[process.params]`, "." or "" for the table) of
    /// `process`, at the line of the key's last part inside the table when it is written there
    /// (checks that relate the params of several processes locate their errors with it).
    pub fn params_error(&self, process: &ProcessSpec, key: &str, message: String) -> ConfigError {
        let leaf = key.rsplit('.').next().unwrap_or("").to_string();
        // The params table and its sub-tables (`[process.params.safety]`), up to the next
        // array entry (`[[process]]`, `[[process.input]]`, `[[chain]]`).
        let rest = &self.source[process.params_span.start..];
        let region = &rest[..rest.find("\n[[").unwrap_or(rest.len())];
        let offset = (!leaf.is_empty())
            .then(|| region.find(&format!("\n{leaf}")))
            .flatten()
            .map(|o| process.params_span.start + o + 1)
            .unwrap_or(process.params_span.start);
        let (line, column) = line_col(&self.source, offset);
        let key = if key == "." || key.is_empty() {
            format!("{}.params", process.name)
        } else {
            format!("{}.params.{key}", process.name)
        };
        ConfigError {
            path: self.path.clone(),
            line,
            column,
            key,
            message,
        }
    }

    /// The publishers of `topic`, by name.
    pub fn publishers_of(&self, topic: &Topic) -> Vec<&str> {
        self.processes
            .iter()
            .filter(|p| p.outputs.contains(topic))
            .map(|p| p.name.as_str())
            .collect()
    }
}

/// Parses TOML into `T`; an error names the file, the line and the key.
pub fn parse_toml<T: DeserializeOwned>(path: &Path, source: &str) -> Result<T, ConfigError> {
    let de = toml::Deserializer::new(source);
    serde_path_to_error::deserialize(de).map_err(|e| {
        let key = clean_key(&e.path().to_string());
        let inner = e.into_inner();
        let (line, column) = inner.span().map_or((0, 0), |s| line_col(source, s.start));
        // One line, and never empty (the TOML parser gives no message for a missing value).
        let message = match inner.message().trim() {
            "" => "no valid TOML value here; a value is a \"string\", a number, true or false, an [array] or an { inline = \"table\" }".to_string(),
            m => m.replace('\n', "; "),
        };
        ConfigError {
            path: path.to_path_buf(),
            line,
            column,
            key: if key == "." { String::new() } else { key },
            message,
        }
    })
}

/// Drops the segments `toml::Spanned` adds to a serde path.
fn clean_key(path: &str) -> String {
    path.split('.')
        .filter(|seg| !seg.starts_with("$__serde_spanned"))
        .collect::<Vec<_>>()
        .join(".")
}

/// Reads a TOML config file into `T` (objects library, trial settings, …).
pub fn load_toml<T: DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let source = std::fs::read_to_string(path).map_err(|e| ConfigError {
        path: path.to_path_buf(),
        line: 0,
        column: 0,
        key: String::new(),
        message: format!("cannot read the file: {e}"),
    })?;
    parse_toml(path, &source)
}

/// CPUs this machine has.
pub fn available_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[graph]
name = "smoke"
prefix = "smoke"

[[process]]
name = "producer"
kind = "smoke-producer"
cpu = 0
priority = 40
period = "10 ms"
outputs = ["smoke/ping"]
[process.params]
count = 100

[[process]]
name = "consumer"
kind = "smoke-consumer"
trigger = "smoke/ping"
outputs = ["smoke/pong"]
[[process.input]]
service = "smoke/ping"
max_age = "50 ms"

[[chain]]
name = "ping to pong"
from = "smoke/ping"
to = "smoke/pong"
budget = "5 ms"
on_miss = "warn"
"#;

    fn parse(src: &str) -> Result<Graph, ConfigError> {
        Graph::parse(Path::new("g.toml"), src, None, 2)
    }

    #[test]
    fn a_good_graph_parses_with_every_field() {
        let g = parse(GOOD).unwrap();
        assert_eq!(g.prefix, "smoke");
        assert_eq!(g.processes.len(), 2);
        let p = &g.processes[0];
        assert_eq!((p.cpu, p.priority), (Some(0), Some(40)));
        assert_eq!(p.release, Release::Periodic(Duration::from_millis(10)));
        let c = &g.processes[1];
        assert_eq!(c.release, Release::Trigger(service::SMOKE_PING));
        assert_eq!(c.inputs[0].max_age, Some(Duration::from_millis(50)));
        assert_eq!(g.chains[0].budget, Duration::from_millis(5));
        assert_eq!(g.chains[0].on_miss, OnMiss::Warn);
        #[derive(Deserialize)]
        struct P {
            count: u32,
        }
        let params: P = g.params(p).unwrap();
        assert_eq!(params.count, 100);
    }

    #[test]
    fn the_environment_prefix_wins_and_is_validated() {
        let g = Graph::parse(Path::new("g.toml"), GOOD, Some("test_42"), 2).unwrap();
        assert_eq!(g.prefix, "test_42");
        let e = Graph::parse(Path::new("g.toml"), GOOD, Some("no/slash"), 2).unwrap_err();
        assert_eq!(e.key, PREFIX_ENV);
    }

    #[test]
    fn a_bad_param_names_its_key_and_line() {
        let g = parse(&GOOD.replace("count = 100", "count = \"many\"")).unwrap();
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct P {
            count: u32,
        }
        let e = g.params::<P>(&g.processes[0]).unwrap_err();
        assert_eq!(e.key, "producer.params.count");
        assert_eq!(e.line, 14, "{e}");
        assert!(e.message.contains("expected u32"), "{e}");
    }

    #[test]
    fn a_params_table_written_only_as_a_sub_table_is_read_and_located() {
        // What toml writers emit for `params = { limits = { count = 3 } }`: no
        // `[process.params]` header of its own.
        let src = GOOD.replace(
            "[process.params]\ncount = 100\n",
            "[process.params.limits]\ncount = \"three\"\n",
        );
        let g = parse(&src).unwrap();
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct Limits {
            count: u32,
        }
        #[derive(Debug, Deserialize)]
        #[allow(dead_code)]
        struct P {
            limits: Limits,
        }
        let e = g.params::<P>(&g.processes[0]).unwrap_err();
        assert_eq!(e.key, "producer.params.limits.count");
        assert_eq!(e.line, 14, "{e}");
        let ok = parse(&src.replace("\"three\"", "3")).unwrap();
        assert_eq!(ok.params::<P>(&ok.processes[0]).unwrap().limits.count, 3);
    }

    #[test]
    fn an_input_names_the_outputs_it_feeds_and_its_state_budget() {
        let src = GOOD.replace(
            "max_age = \"50 ms\"\n",
            "max_age = \"50 ms\"\nstate_age = \"25 ms\"\nfeeds = [\"smoke/pong\"]\n",
        );
        let g = parse(&src).unwrap();
        let i = &g.processes[1].inputs[0];
        assert_eq!(i.state_age, Some(Duration::from_millis(25)));
        assert_eq!(i.feeds, Some(vec![service::SMOKE_PONG]));
        assert!(i.feeds(&service::SMOKE_PONG) && !i.feeds(&service::SMOKE_PING));
        // Without `feeds`, an input feeds every output.
        assert!(parse(GOOD).unwrap().processes[1].inputs[0].feeds(&service::SMOKE_PING));

        // A topic that is not one of the process's outputs is refused, naming them.
        let bad = GOOD.replace(
            "max_age = \"50 ms\"\n",
            "max_age = \"50 ms\"\nfeeds = [\"smoke/ping\"]\n",
        );
        let e = parse(&bad).unwrap_err();
        assert_eq!(e.key, "process[1].input[0].feeds[0]");
        assert!(e.message.contains("its outputs are: smoke/pong"), "{e}");
    }

    #[test]
    fn a_toml_error_is_one_line_and_never_empty() {
        let e = parse("[graph]\nname = ").unwrap_err();
        assert_eq!((e.line, e.column), (2, 8), "{e}");
        assert!(e.message.starts_with("no valid TOML value here"), "{e}");
        let e = parse("[graph\n").unwrap_err();
        assert_eq!(e.message, "invalid table header; expected `.`, `]`");
    }

    #[test]
    fn line_col_counts_from_one() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }

    /// A graph of `n` recorders (no period, no outputs: the smallest valid entry).
    fn many(n: usize) -> String {
        let mut src = String::from("[graph]\nname = \"many\"\nprefix = \"many\"\n");
        for i in 0..n {
            src += &format!("[[process]]\nname = \"p{i}\"\nkind = \"recorder\"\n");
        }
        src
    }

    const NO_LIMITS: Limits = Limits {
        file_bytes: usize::MAX,
        processes: usize::MAX,
        inputs: usize::MAX,
        outputs: usize::MAX,
        chains: usize::MAX,
    };

    #[test]
    fn forty_thousand_processes_are_checked_in_linear_time() {
        // The duplicate-name check compared every name with every earlier one: 40 000
        // processes took 4.9 s, 450 000 more than a minute. Without the bounds, the checks
        // alone must now take well under a second (release build) and still find a duplicate.
        let src = many(40_000);
        let start = std::time::Instant::now();
        let g = Graph::parse_within(Path::new("g.toml"), &src, None, 2, &NO_LIMITS).unwrap();
        let took = start.elapsed();
        assert_eq!(g.processes.len(), 40_000);
        assert_eq!(g.processes[39_999].name, "p39999");
        // Each entry's line, found without rescanning the file for every entry.
        assert_eq!(g.processes[39_999].line, 3 * 39_999 + 4);
        eprintln!("40 000 processes parsed and checked in {took:?}");
        if !cfg!(debug_assertions) {
            assert!(
                took < Duration::from_secs(1),
                "40 000 processes took {took:?}"
            );
        }

        let dup = format!("{src}[[process]]\nname = \"p17\"\nkind = \"recorder\"\n");
        let start = std::time::Instant::now();
        let e = Graph::parse_within(Path::new("g.toml"), &dup, None, 2, &NO_LIMITS).unwrap_err();
        let took = start.elapsed();
        assert_eq!(e.key, "process[40000].name");
        assert!(
            e.message
                .contains("\"p17\" (process[17], line 56, is the first)"),
            "{e}"
        );
        assert_eq!(e.line, 3 * 40_000 + 5);
        if !cfg!(debug_assertions) {
            assert!(took < Duration::from_secs(1), "the duplicate took {took:?}");
        }
    }

    #[test]
    fn a_file_above_the_size_bound_is_refused_before_it_is_parsed() {
        let src = many(40_000);
        assert!(src.len() > LIMITS.file_bytes);
        let start = std::time::Instant::now();
        let e = parse(&src).unwrap_err();
        assert!(start.elapsed() < Duration::from_millis(100));
        assert_eq!((e.line, e.key.as_str()), (0, ""));
        assert!(
            e.message.contains(&format!(
                "above the {} bytes a graph file may have",
                LIMITS.file_bytes
            )),
            "{e}"
        );
        // Text that is not TOML at all is refused by size just the same.
        let e = parse(&"\u{0}".repeat(LIMITS.file_bytes + 1)).unwrap_err();
        assert!(e.message.contains("bytes a graph file may have"), "{e}");
    }

    #[test]
    fn a_device_that_never_ends_is_read_only_up_to_the_bound() {
        let e = read_bounded(Path::new("/dev/zero"), 4096).unwrap_err();
        assert!(
            e.message
                .contains("has more than 4096 bytes, above the 4096"),
            "{e}"
        );
        let e = read_bounded(Path::new("/nonexistent/g.toml"), 4096).unwrap_err();
        assert!(e.message.starts_with("cannot read the graph file"), "{e}");
    }

    #[test]
    fn more_processes_inputs_outputs_or_chains_than_the_bounds_are_refused() {
        let e = parse(&many(LIMITS.processes + 1)).unwrap_err();
        assert_eq!(e.key, "process");
        assert!(e.message.starts_with("257 processes, above the 256"), "{e}");
        // The line of the first entry beyond the bound.
        assert_eq!(e.line, 3 * 256 + 4, "{e}");
        assert!(parse(&many(LIMITS.processes)).is_ok());

        let inputs: String = (0..65)
            .map(|_| "[[process.input]]\nservice = \"smoke/ping\"\n")
            .collect();
        let e = parse(&GOOD.replace("[[process.input]]\nservice = \"smoke/ping\"\n", &inputs))
            .unwrap_err();
        assert_eq!(e.key, "process[1].input");
        assert!(e.message.starts_with("65 inputs, above the 64"), "{e}");

        let outputs = vec!["\"smoke/ping\""; 65].join(", ");
        let e = parse(&GOOD.replace(
            "outputs = [\"smoke/ping\"]",
            &format!("outputs = [{outputs}]"),
        ))
        .unwrap_err();
        assert_eq!(e.key, "process[0].outputs");
        assert!(e.message.starts_with("65 outputs, above the 64"), "{e}");

        let chain = "[[chain]]\nname = \"c\"\nfrom = \"smoke/ping\"\nto = \"smoke/pong\"\nbudget = \"5 ms\"\n";
        let e = parse(&format!("{GOOD}{}", chain.repeat(256))).unwrap_err();
        assert_eq!(e.key, "chain");
        assert!(e.message.starts_with("257 chains, above the 256"), "{e}");
    }

    #[test]
    fn a_process_name_that_climbs_out_of_the_run_folder_is_refused() {
        let e = parse(&GOOD.replace("name = \"producer\"", "name = \"../../x\"")).unwrap_err();
        assert_eq!((e.key.as_str(), e.line), ("process[0].name", 7), "{e}");
        assert!(
            e.message.starts_with("process name \"../../x\" is not accepted: use 1–32 characters of a–z, 0–9, '_' and '-'"),
            "{e}"
        );
        for bad in [
            "",
            ".",
            "a/b",
            "Producer",
            "pro ducer",
            "x\\u001b[2J",
            &"p".repeat(33),
        ] {
            let src = GOOD.replace("name = \"producer\"", &format!("name = \"{bad}\""));
            assert_eq!(parse(&src).unwrap_err().key, "process[0].name", "{bad:?}");
        }
    }

    #[test]
    fn graph_names_backends_services_and_chain_names_are_checked_too() {
        let e = parse(&GOOD.replace("name = \"smoke\"", "name = \"../runs\"")).unwrap_err();
        assert_eq!(e.key, "graph.name");
        assert!(e.message.contains("names the run folder"), "{e}");

        let e = parse(&GOOD.replace(
            "kind = \"smoke-consumer\"",
            "kind = \"smoke-consumer\"\nbackend = \"../dev\"",
        ))
        .unwrap_err();
        assert_eq!(e.key, "process[1].backend");

        let e = parse(&GOOD.replace(
            "outputs = [\"smoke/pong\"]",
            "outputs = [\"smoke/../pong\"]",
        ))
        .unwrap_err();
        assert_eq!(e.key, "process[1].outputs[0]");
        assert!(
            e.message
                .contains("is not a service name: a service name is 1–64 characters"),
            "{e}"
        );
        let e = parse(&GOOD.replace("outputs = [\"smoke/pong\"]", "outputs = [\"smoke/pang\"]"))
            .unwrap_err();
        assert!(
            e.message
                .starts_with("unknown service \"smoke/pang\"; known services: camera/frame"),
            "{e}"
        );

        let e = parse(&GOOD.replace("name = \"ping to pong\"", "name = \"ping\\u001b[2Jpong\""))
            .unwrap_err();
        assert_eq!(e.key, "chain[0].name");
        assert!(e.message.contains("\"ping\\u{1b}[2Jpong\""), "{e}");

        let e = parse(&GOOD.replace("prefix = \"smoke\"", "prefix = \"../smoke\"")).unwrap_err();
        assert_eq!(e.key, "graph.prefix");
    }

    #[test]
    fn a_huge_value_is_not_echoed_whole() {
        let huge = "x".repeat(100_000);
        let e = parse(&GOOD.replace("kind = \"smoke-producer\"", &format!("kind = \"{huge}\"")))
            .unwrap_err();
        assert_eq!(e.key, "process[0].kind");
        assert!(e.message.len() < 1_000, "{} bytes", e.message.len());
        assert!(e.message.contains("(100000 characters)"), "{e}");
    }

    #[test]
    fn zero_ages_and_deadlines_are_refused() {
        let e = parse(&GOOD.replace("max_age = \"50 ms\"", "max_age = \"0 ns\"")).unwrap_err();
        assert_eq!(
            (e.key.as_str(), e.line),
            ("process[1].input[0].max_age", 23),
            "{e}"
        );
        assert!(
            e.message
                .starts_with("\"0 ns\" is zero, so every message would be rejected as stale"),
            "{e}"
        );
        // 0.1 ns rounds to zero nanoseconds.
        assert!(parse(&GOOD.replace("max_age = \"50 ms\"", "max_age = \"0.1 ns\"")).is_err());
        let e = parse(&GOOD.replace(
            "max_age = \"50 ms\"",
            "max_age = \"50 ms\"\nstate_age = \"0 s\"",
        ))
        .unwrap_err();
        assert_eq!(e.key, "process[1].input[0].state_age");
        let e = parse(&GOOD.replace(
            "period = \"10 ms\"",
            "period = \"10 ms\"\ndeadline = \"0 ms\"",
        ))
        .unwrap_err();
        assert_eq!(e.key, "process[0].deadline");
        assert!(e.message.contains("every step would miss it"), "{e}");
        assert!(parse(&GOOD.replace("max_age = \"50 ms\"", "max_age = \"1 ns\"")).is_ok());
    }

    #[test]
    fn a_service_listed_twice_by_one_process_is_refused() {
        let e = parse(&GOOD.replace(
            "outputs = [\"smoke/ping\"]",
            "outputs = [\"smoke/ping\", \"smoke/ping\"]",
        ))
        .unwrap_err();
        assert_eq!(e.key, "process[0].outputs[1]");
        assert!(e.message.contains("listed twice"), "{e}");
        let e = parse(&GOOD.replace(
            "max_age = \"50 ms\"\n",
            "max_age = \"50 ms\"\n[[process.input]]\nservice = \"smoke/ping\"\n",
        ))
        .unwrap_err();
        assert_eq!(e.key, "process[1].input[1].service");
        assert!(
            e.message.contains("already an input of this process"),
            "{e}"
        );
    }

    #[test]
    fn deeply_nested_values_are_an_error_not_a_stack_overflow() {
        for (open, close) in [("[", "]"), ("{a=", "}")] {
            let depth = 200_000;
            let src = GOOD.replace(
                "count = 100",
                &format!("count = {}1{}", open.repeat(depth), close.repeat(depth)),
            );
            assert!(src.len() <= LIMITS.file_bytes);
            let e = parse(&src).unwrap_err();
            assert!(e.line > 0, "{e}");
        }
    }
}
