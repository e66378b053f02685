//! `deftgrip install --graph FILE`: the robot PC as a deployment. Writes a systemd unit that
//! starts the graph's supervisor at boot as the cell's user, with the realtime limits the graph
//! needs and a stop timeout long enough for the supervisor's orderly stop, and a udev rules file
//! for the USB serial adapters; `--dry-run` prints both and writes nothing.
//!
//! Everything is checked before anything is written: the graph as `deftgrip check` checks it,
//! the user (not root unless `--allow-root`), that the user may read the graph, run every
//! binary the graph needs and write run folders into the working directory, and that every
//! path can stand in a unit file as it is.

use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

use anyhow::{Context, Result, bail};
use clap::Args;
use runtime::graph::{Graph, PREFIX_ENV};

use crate::{delays, params_check};

/// The unit, with `@KEY@` placeholders ([`fill`]).
const UNIT_TEMPLATE: &str = include_str!("../deploy/deftgrip-graph.service.in");
/// The udev rules, the same for every graph.
pub const UDEV_RULES: &str = include_str!("../deploy/99-deftgrip-serial.rules");
/// The rules file's name: after udev's own rules, so its group and mode win.
pub const UDEV_RULES_NAME: &str = "99-deftgrip-serial.rules";
/// The binary the unit starts.
const SUPERVISOR: &str = "deftgrip-supervisor";
/// Where systemd reads the administrator's units.
const SYSTEM_UNIT_DIR: &str = "/etc/systemd/system";
/// Added to the supervisor's longest orderly stop for its own start-up and summary.
const STOP_MARGIN_S: u64 = 10;
/// `LimitRTPRIO` of a graph that asks for no priority.
const DEFAULT_RTPRIO: i32 = 99;
/// The group that owns serial devices on Debian.
const SERIAL_GROUP: &str = "dialout";

/// `deftgrip install`'s options.
#[derive(Debug, Args)]
pub struct InstallArgs {
    /// Graph file; validated as `deftgrip check` does.
    #[arg(long)]
    graph: PathBuf,
    /// User the graph runs as (default: the invoking user, the one behind sudo).
    #[arg(long)]
    user: Option<String>,
    /// Let the graph run as root.
    #[arg(long)]
    allow_root: bool,
    /// Folder with deftgrip-supervisor and the process binaries (default: the folder of this
    /// deftgrip executable).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// The unit's working directory, where the supervisor writes its run folders (runs/…);
    /// default: the current directory.
    #[arg(long)]
    working_dir: Option<PathBuf>,
    /// Unit name (default: deftgrip-<graph name>.service).
    #[arg(long)]
    name: Option<String>,
    /// Folder the unit is written to.
    #[arg(long, default_value = SYSTEM_UNIT_DIR)]
    unit_dir: PathBuf,
    /// Folder the udev rules are written to.
    #[arg(long, default_value = "/etc/udev/rules.d")]
    udev_dir: PathBuf,
    /// Print both files and the next steps; write nothing.
    #[arg(long)]
    dry_run: bool,
}

/// A user, as `id` reports it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct User {
    /// Login name.
    pub name: String,
    /// User id.
    pub uid: u32,
    /// Every group id, the primary one included.
    pub gids: Vec<u32>,
    /// Every group name.
    pub groups: Vec<String>,
}

/// What the unit says, resolved and checked.
#[derive(Debug, Clone, PartialEq)]
pub struct Unit {
    /// Unit file name, `….service`.
    pub name: String,
    /// `[graph] name`.
    pub graph_name: String,
    /// The graph file, absolute.
    pub graph_file: PathBuf,
    /// `DEFTGRIP_PREFIX` at install time, carried into the unit.
    pub prefix_override: Option<String>,
    /// The user the supervisor runs as.
    pub user: String,
    /// The supervisor's working directory, absolute.
    pub working_dir: PathBuf,
    /// The binaries' folder, absolute.
    pub bin_dir: PathBuf,
    /// `LimitRTPRIO`.
    pub rtprio: i32,
    /// The processes the supervisor starts and stops.
    pub processes: usize,
    /// The supervisor's SIGTERM → SIGKILL grace per process, milliseconds.
    pub stop_grace_ms: u64,
    /// The serial devices the graph names (`/dev/serial/…`, `/dev/tty…`).
    pub serial_devices: Vec<String>,
}

impl Unit {
    /// `TimeoutStopSec`: the supervisor's longest orderly stop (every process given its whole
    /// grace, one after the other) and a margin.
    pub fn stop_timeout_s(&self) -> u64 {
        (self.processes as u64 * self.stop_grace_ms).div_ceil(1000) + STOP_MARGIN_S
    }

    /// The unit file.
    pub fn render(&self) -> String {
        let graph_file = self.graph_file.display().to_string();
        let bin_dir = self.bin_dir.display().to_string();
        let working_dir = self.working_dir.display().to_string();
        let environment = self
            .prefix_override
            .as_ref()
            .map_or(String::new(), |p| format!("Environment={PREFIX_ENV}={p}"));
        let groups = if self.serial_devices.is_empty() {
            String::new()
        } else {
            format!("SupplementaryGroups={SERIAL_GROUP}")
        };
        let stop_explained = format!(
            "{} processes × {} ms + {STOP_MARGIN_S} s",
            self.processes, self.stop_grace_ms
        );
        fill(
            UNIT_TEMPLATE,
            &[
                ("UNIT", self.name.clone()),
                ("GRAPH_NAME", unit_text(&self.graph_name)),
                ("GRAPH_FILE", graph_file),
                ("DEVICE_DEPENDENCIES", self.device_dependencies()),
                ("USER", self.user.clone()),
                ("SUPPLEMENTARY_GROUPS", groups),
                ("WORKING_DIR", working_dir),
                ("ENVIRONMENT", environment),
                ("BIN_DIR", bin_dir),
                ("RTPRIO", self.rtprio.to_string()),
                ("STOP_EXPLAINED", stop_explained),
                ("STOP_S", self.stop_timeout_s().to_string()),
            ],
        )
    }

    /// `Wants=`/`After=` on the serial devices' device units, so that at boot the supervisor
    /// starts once udev has made them (or their start timed out).
    fn device_dependencies(&self) -> String {
        if self.serial_devices.is_empty() {
            return String::new();
        }
        let units: Vec<String> = self.serial_devices.iter().map(|d| device_unit(d)).collect();
        let units = units.join(" ");
        format!("Wants={units}\nAfter={units}")
    }
}

/// Replaces every `@KEY@` of `template`; a line that is only a placeholder whose value is
/// empty is dropped.
fn fill(template: &str, values: &[(&str, String)]) -> String {
    let mut out = String::with_capacity(template.len() + 512);
    for line in template.lines() {
        let mut text = line.to_string();
        for (key, value) in values {
            text = text.replace(&format!("@{key}@"), value);
        }
        if text.is_empty() && !line.is_empty() {
            continue;
        }
        out.push_str(&text);
        out.push('\n');
    }
    out
}

/// Free text in a unit file: `%` starts a specifier there, so it is doubled.
fn unit_text(text: &str) -> String {
    text.replace('%', "%%")
}

/// The device unit systemd makes for `path` (`systemd-escape --path --suffix=device`).
pub fn device_unit(path: &str) -> String {
    let trimmed = path.trim_matches('/');
    let mut name = String::new();
    for (i, b) in trimmed.bytes().enumerate() {
        match b {
            b'/' => name.push('-'),
            b'.' if i == 0 => name.push_str("\\x2e"),
            b'a'..=b'z' | b'A'..=b'Z' | b'0'..=b'9' | b':' | b'_' | b'.' => name.push(b as char),
            _ => name.push_str(&format!("\\x{b:02x}")),
        }
    }
    format!("{name}.device")
}

/// The unit's name: `name` (with `.service` added when it lacks it), else
/// `deftgrip-<graph name>.service`; refused when systemd would not take it.
pub fn unit_name(name: Option<&str>, graph_name: &str) -> Result<String> {
    let (given, what) = match name {
        Some(n) => (n.to_string(), "--name".to_string()),
        None => (
            format!("deftgrip-{graph_name}"),
            format!("the default unit name (from the graph's name \"{graph_name}\")"),
        ),
    };
    let full = if given.ends_with(".service") {
        given
    } else {
        format!("{given}.service")
    };
    let stem = full.trim_end_matches(".service");
    let valid = !stem.is_empty()
        && full.len() <= 255
        && stem
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b":_.-".contains(&b));
    if !valid {
        bail!(
            "{what} \"{full}\" is not a unit name systemd accepts: use 1–247 ASCII letters, digits, ':', '_', '.' or '-', ending in .service (give one with --name NAME)"
        );
    }
    Ok(full)
}

/// The highest SCHED_FIFO priority any process of `graph` asks for, or [`DEFAULT_RTPRIO`].
pub fn highest_priority(graph: &Graph) -> i32 {
    graph
        .processes
        .iter()
        .filter_map(|p| p.priority)
        .max()
        .unwrap_or(DEFAULT_RTPRIO)
}

/// The serial devices `graph`'s params name: every string under `[process.params]` that
/// starts with `/dev/serial/` or `/dev/tty`, once each, in file order.
pub fn serial_devices(graph: &Graph) -> Result<Vec<String>> {
    let mut found = Vec::new();
    for p in &graph.processes {
        let params: toml::Table = graph.params(p)?;
        collect_serial(&toml::Value::Table(params), &mut found);
    }
    Ok(found)
}

fn collect_serial(value: &toml::Value, found: &mut Vec<String>) {
    match value {
        toml::Value::String(s)
            if (s.starts_with("/dev/serial/") || s.starts_with("/dev/tty"))
                && !found.contains(s) =>
        {
            found.push(s.clone());
        }
        toml::Value::Array(items) => items.iter().for_each(|v| collect_serial(v, found)),
        toml::Value::Table(table) => table.values().for_each(|v| collect_serial(v, found)),
        _ => {}
    }
}

/// The graph at `path`, checked as `deftgrip check` checks it: the file, every process's
/// params and ports, and the delay model beside it.
fn checked_graph(path: &Path) -> Result<Graph> {
    let graph = Graph::load(path)?;
    for p in &graph.processes {
        params_check::check(&graph, p)?;
    }
    delays::DelayModel::beside(&graph)?;
    Ok(graph)
}

/// Runs `id ARGS` and returns what it printed, or its complaint as the error.
fn id(args: &[&str]) -> Result<String> {
    let out = Command::new("id")
        .args(args)
        .output()
        .context("running id (coreutils) to look the user up")?;
    if !out.status.success() {
        bail!("{}", String::from_utf8_lossy(&out.stderr).trim());
    }
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Looks `name` up with `id`.
pub fn lookup_user(name: &str) -> Result<User> {
    let fail = |e: anyhow::Error| {
        anyhow::anyhow!(
            "--user {name}: no such user ({e}); give an existing user, e.g. one made with `useradd --system --create-home --groups {SERIAL_GROUP} cell`"
        )
    };
    let uid = id(&["-u", name]).map_err(fail)?;
    let gids = id(&["-G", name]).map_err(fail)?;
    let groups = id(&["-Gn", name]).map_err(fail)?;
    Ok(User {
        name: name.to_string(),
        uid: uid
            .parse()
            .with_context(|| format!("id -u {name} printed {uid:?}"))?,
        gids: gids
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .with_context(|| format!("id -G {name} printed {gids:?}"))?,
        groups: groups.split_whitespace().map(str::to_string).collect(),
    })
}

/// The user behind sudo when there is one, else this process's user.
fn invoking_user() -> Result<String> {
    match std::env::var("SUDO_USER") {
        Ok(u) if !u.is_empty() => Ok(u),
        _ => id(&["-un"]),
    }
}

/// The user the graph will run as: `--user`, else the invoking user; root only with
/// `allow_root`.
fn cell_user(name: Option<&str>, allow_root: bool) -> Result<User> {
    let name = match name {
        Some(n) => n.to_string(),
        None => invoking_user()?,
    };
    let user = lookup_user(&name)?;
    if user.uid == 0 && !allow_root {
        bail!(
            "the graph would run as root ({name}, uid 0); refused: give the cell's user with --user NAME (it needs group {SERIAL_GROUP} for serial devices), or --allow-root to run the graph as root anyway"
        );
    }
    Ok(user)
}

// Access bits of a file's mode, as they stand for `other`.
/// May read.
const READ: u32 = 0o4;
/// May write.
const WRITE: u32 = 0o2;
/// May run (a file) or enter (a folder).
const EXECUTE: u32 = 0o1;

/// Whether `user` has the `want` bits on a file with `meta`, by its mode bits (ACLs are not
/// read). Root may do anything but run a file nobody may run.
fn permitted(user: &User, meta: &std::fs::Metadata, want: u32) -> bool {
    let mode = meta.mode();
    if user.uid == 0 {
        return want & EXECUTE == 0 || meta.is_dir() || mode & 0o111 != 0;
    }
    let shift = if meta.uid() == user.uid {
        6
    } else if user.gids.contains(&meta.gid()) {
        3
    } else {
        0
    };
    (mode >> shift) & want == want
}

/// Refuses `path` (`what`, e.g. "the graph file") unless `user` can reach it (enter every
/// folder above it) and has the `want` bits on it.
fn check_access(user: &User, path: &Path, want: u32, what: &str) -> Result<()> {
    for dir in path
        .ancestors()
        .skip(1)
        .filter(|d| !d.as_os_str().is_empty())
    {
        let meta = std::fs::metadata(dir).with_context(|| format!("reading {}", dir.display()))?;
        if !permitted(user, &meta, EXECUTE) {
            bail!(
                "{what} {}: user {} may not enter {} (mode {:o}, owner uid {}); give a path that user can reach",
                path.display(),
                user.name,
                dir.display(),
                meta.mode() & 0o7777,
                meta.uid()
            );
        }
    }
    let meta = std::fs::metadata(path).with_context(|| format!("{what} {}", path.display()))?;
    if !permitted(user, &meta, want) {
        let verb = match want {
            READ => "read",
            EXECUTE => "run",
            _ => "write into",
        };
        bail!(
            "{what} {}: user {} may not {verb} it (mode {:o}, owner uid {})",
            path.display(),
            user.name,
            meta.mode() & 0o7777,
            meta.uid()
        );
    }
    Ok(())
}

/// Refuses a path a unit file would have to quote or escape (`what` names the option).
fn check_unit_path(path: &Path, what: &str) -> Result<()> {
    let text = path.to_str().with_context(|| {
        format!(
            "{what} {}: not UTF-8, which a unit file cannot hold",
            path.display()
        )
    })?;
    if let Some(c) = text
        .chars()
        .find(|c| c.is_whitespace() || c.is_control() || "\"'\\%$;".contains(*c))
    {
        bail!(
            "{what} {text}: contains {c:?}, which a unit file would have to escape; use a path of letters, digits and / . _ - + , : @ = ~"
        );
    }
    Ok(())
}

/// An existing folder, absolute and with symbolic links resolved.
fn absolute_dir(path: &Path, what: &str) -> Result<PathBuf> {
    let abs = std::fs::canonicalize(path)
        .with_context(|| format!("{what} {}: no such folder", path.display()))?;
    if !abs.is_dir() {
        bail!("{what} {}: not a folder", path.display());
    }
    Ok(abs)
}

/// The folder of the running deftgrip executable.
fn own_bin_dir() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("finding this deftgrip executable")?;
    exe.parent()
        .map(Path::to_path_buf)
        .context("this deftgrip executable has no folder")
}

/// Refuses a bin folder that lacks a binary the unit starts (the supervisor and every
/// process's), or one `user` may not run.
fn check_binaries(bin_dir: &Path, binaries: &[String], user: &User) -> Result<()> {
    let missing: Vec<&str> = binaries
        .iter()
        .filter(|b| !bin_dir.join(b).is_file())
        .map(String::as_str)
        .collect();
    if !missing.is_empty() {
        bail!(
            "--bin-dir {}: {} not found there (the unit starts {}); build them (cargo build --release --workspace --bins) or give the folder that holds them with --bin-dir",
            bin_dir.display(),
            missing.join(", "),
            binaries.join(", ")
        );
    }
    for b in binaries {
        check_access(user, &bin_dir.join(b), READ | EXECUTE, "binary")?;
    }
    Ok(())
}

/// The binaries the unit starts: the supervisor, then every process's, once each.
fn binaries_of(supervised: &supervisor::Plan) -> Vec<String> {
    let mut binaries = vec![SUPERVISOR.to_string()];
    for p in &supervised.processes {
        if !binaries.contains(&p.binary) {
            binaries.push(p.binary.clone());
        }
    }
    binaries
}

/// Everything the unit needs, checked.
fn plan(args: &InstallArgs, user: &User) -> Result<Unit> {
    let graph_file = std::fs::canonicalize(&args.graph)
        .with_context(|| format!("graph file {}", args.graph.display()))?;
    let graph = checked_graph(&graph_file)?;
    let supervised = supervisor::Plan::new(&graph)?;
    let bin_dir = match &args.bin_dir {
        Some(dir) => absolute_dir(dir, "--bin-dir")?,
        None => own_bin_dir()?,
    };
    let working_dir = absolute_dir(
        args.working_dir.as_deref().unwrap_or(Path::new(".")),
        "--working-dir",
    )?;
    check_unit_path(&graph_file, "graph file")?;
    check_unit_path(&bin_dir, "--bin-dir")?;
    check_unit_path(&working_dir, "--working-dir")?;
    check_binaries(&bin_dir, &binaries_of(&supervised), user)?;
    check_access(user, &graph_file, READ, "graph file")?;
    check_access(user, &working_dir, WRITE | EXECUTE, "--working-dir")?;
    Ok(Unit {
        name: unit_name(args.name.as_deref(), &graph.name)?,
        graph_name: graph.name.clone(),
        graph_file,
        prefix_override: std::env::var(PREFIX_ENV).ok().filter(|p| !p.is_empty()),
        user: user.name.clone(),
        working_dir,
        bin_dir,
        rtprio: highest_priority(&graph),
        processes: supervised.processes.len(),
        stop_grace_ms: supervised.settings.stop_grace_ms,
        serial_devices: serial_devices(&graph)?,
    })
}

/// Notes on what the unit cannot arrange itself.
fn notes(unit: &Unit, user: &User) -> Vec<String> {
    let mut notes = Vec::new();
    if !unit.serial_devices.is_empty()
        && user.uid != 0
        && !user.groups.iter().any(|g| g == SERIAL_GROUP)
    {
        notes.push(format!(
            "user {} is not in group {SERIAL_GROUP}: the unit adds the group for its own processes, but running the graph by hand as {} needs `usermod -aG {SERIAL_GROUP} {}` (and a new login)",
            user.name, user.name, user.name
        ));
    }
    let absent: Vec<&str> = unit
        .serial_devices
        .iter()
        .filter(|d| !Path::new(d).exists())
        .map(String::as_str)
        .collect();
    if !absent.is_empty() {
        notes.push(format!(
            "not present now: {}; at boot the unit waits for them (up to systemd's device timeout, 90 s by default)",
            absent.join(", ")
        ));
    }
    if user.uid >= 1000 && !logind_keeps_ipc() {
        notes.push(format!(
            "user {} (uid {}) is a regular user: systemd-logind removes its shared memory when its last login ends (RemoveIPC=yes, the default), under the running graph; set RemoveIPC=no in /etc/systemd/logind.conf, or run the cell as a system user (useradd --system)",
            user.name, user.uid
        ));
    }
    notes
}

/// Whether logind's configuration says `RemoveIPC=no`.
fn logind_keeps_ipc() -> bool {
    let mut files = vec![PathBuf::from("/etc/systemd/logind.conf")];
    if let Ok(dir) = std::fs::read_dir("/etc/systemd/logind.conf.d") {
        files.extend(dir.flatten().map(|e| e.path()));
    }
    files.iter().any(|f| {
        std::fs::read_to_string(f).is_ok_and(|text| {
            text.lines().any(|l| {
                l.trim()
                    .replace(' ', "")
                    .eq_ignore_ascii_case("RemoveIPC=no")
            })
        })
    })
}

/// What to run once the files are in place.
fn next_steps(unit: &Unit, unit_path: &Path, in_system_dir: bool) -> String {
    let name = &unit.name;
    let enable = if in_system_dir {
        format!("  systemctl daemon-reload\n  systemctl enable --now {name}\n")
    } else {
        format!(
            "  systemctl link {}   (systemd reads units from {SYSTEM_UNIT_DIR}; this links the file there)\n  systemctl daemon-reload\n  systemctl enable --now {name}\n",
            unit_path.display()
        )
    };
    format!(
        "next, as root:\n  udevadm control --reload\n  udevadm trigger --action=add --subsystem-match=usb-serial --subsystem-match=tty\n{enable}then:\n  systemctl status {name}\n  journalctl -u {name} -f\n"
    )
}

/// Writes `text` to `path`, mode 0644, saying so.
fn write_file(path: &Path, text: &str) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let existed = path.exists();
    std::fs::write(path, text).with_context(|| {
        format!(
            "writing {} (run as root, e.g. with sudo; or --dry-run to print the files)",
            path.display()
        )
    })?;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o644))
        .with_context(|| format!("setting the mode of {}", path.display()))?;
    println!(
        "{} {}",
        if existed { "replaced" } else { "wrote" },
        path.display()
    );
    Ok(())
}

/// `deftgrip install`.
pub fn command(args: &InstallArgs) -> Result<ExitCode> {
    let user = cell_user(args.user.as_deref(), args.allow_root)?;
    let unit = plan(args, &user)?;
    let unit_path = args.unit_dir.join(&unit.name);
    let rules_path = args.udev_dir.join(UDEV_RULES_NAME);
    let text = unit.render();
    if args.dry_run {
        println!("# {}\n{text}", unit_path.display());
        println!("# {}\n{UDEV_RULES}", rules_path.display());
    } else {
        for dir in [&args.unit_dir, &args.udev_dir] {
            if !dir.is_dir() {
                bail!(
                    "{}: no such folder; give an existing one with --unit-dir / --udev-dir",
                    dir.display()
                );
            }
        }
        write_file(&unit_path, &text)?;
        write_file(&rules_path, UDEV_RULES)?;
    }
    println!(
        "{}: deftgrip-supervisor as user {} (uid {}) in {}, LimitRTPRIO={}, TimeoutStopSec={}s",
        unit.name,
        unit.user,
        user.uid,
        unit.working_dir.display(),
        unit.rtprio,
        unit.stop_timeout_s()
    );
    if !unit.serial_devices.is_empty() {
        println!("serial devices: {}", unit.serial_devices.join(", "));
    }
    for note in notes(&unit, &user) {
        println!("note: {note}");
    }
    let in_system_dir = args.unit_dir == Path::new(SYSTEM_UNIT_DIR);
    print!("{}", next_steps(&unit, &unit_path, in_system_dir));
    if args.dry_run {
        println!("(--dry-run: nothing was written)");
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn graph(file: &str) -> Graph {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("graphs")
            .join(file);
        let source = std::fs::read_to_string(&path).unwrap();
        Graph::parse(&path, &source, None, 2).unwrap()
    }

    fn unit_of(file: &str) -> Unit {
        let g = graph(file);
        let plan = supervisor::Plan::new(&g).unwrap();
        Unit {
            name: unit_name(None, &g.name).unwrap(),
            graph_name: g.name.clone(),
            graph_file: g.path.clone(),
            prefix_override: None,
            user: "cell".into(),
            working_dir: "/srv/cell".into(),
            bin_dir: "/opt/deftgrip/bin".into(),
            rtprio: highest_priority(&g),
            processes: plan.processes.len(),
            stop_grace_ms: plan.settings.stop_grace_ms,
            serial_devices: serial_devices(&g).unwrap(),
        }
    }

    /// The value of `key=` in a unit file, when it has exactly one.
    fn value<'a>(text: &'a str, key: &str) -> &'a str {
        let found: Vec<&str> = text
            .lines()
            .filter_map(|l| l.strip_prefix(&format!("{key}=")))
            .collect();
        assert_eq!(found.len(), 1, "{key}= in\n{text}");
        found[0]
    }

    #[test]
    fn the_t42_cells_unit_runs_its_supervisor_with_its_limits_and_waits_for_its_serial_devices() {
        let unit = unit_of("t42-cell.toml");
        let text = unit.render();
        assert_eq!(unit.name, "deftgrip-t42-cell.service");
        assert_eq!(value(&text, "User"), "cell");
        assert_eq!(value(&text, "WorkingDirectory"), "/srv/cell");
        let graph = unit.graph_file.display();
        assert_eq!(
            value(&text, "ExecStart"),
            format!(
                "/opt/deftgrip/bin/deftgrip-supervisor --graph {graph} --bin-dir /opt/deftgrip/bin"
            )
        );
        // The actuator asks for 86, the highest of the graph.
        assert_eq!(value(&text, "LimitRTPRIO"), "86");
        assert_eq!(value(&text, "LimitMEMLOCK"), "infinity");
        assert_eq!(value(&text, "Restart"), "on-failure");
        assert_eq!(value(&text, "KillSignal"), "SIGTERM");
        assert_eq!(value(&text, "KillMode"), "mixed");
        // Seven processes under the supervisor, 2 s of grace each, and the margin.
        assert_eq!(unit.processes, 7);
        assert_eq!(value(&text, "TimeoutStopSec"), "24s");
        assert_eq!(value(&text, "SupplementaryGroups"), "dialout");
        assert_eq!(
            unit.serial_devices,
            [
                "/dev/serial/by-id/usb-tactile-board-if00",
                "/dev/serial/by-id/usb-FTDI_USB__-__Serial_Converter_XXXX-if00-port0"
            ]
        );
        let wants = value(&text, "Wants");
        assert_eq!(wants, value(&text, "After"));
        assert!(
            wants.contains(
                "dev-serial-by\\x2did-usb\\x2dFTDI_USB__\\x2d__Serial_Converter_XXXX\\x2dif00\\x2dport0.device"
            ),
            "{wants}"
        );
        assert!(!text.contains('@'), "a placeholder is left:\n{text}");
        assert!(!text.contains("Environment="), "{text}");
    }

    #[test]
    fn the_sim_cells_unit_has_no_device_lines_and_its_own_limits() {
        let unit = unit_of("sim-cell.toml");
        let text = unit.render();
        assert_eq!(unit.name, "deftgrip-sim-cell.service");
        assert_eq!(value(&text, "LimitRTPRIO"), "86");
        assert_eq!(
            value(&text, "TimeoutStopSec"),
            format!("{}s", unit.processes as u64 * 2 + STOP_MARGIN_S)
        );
        assert_eq!(unit.processes, 11);
        for key in ["Wants=", "After=", "SupplementaryGroups=", "Environment="] {
            assert!(!text.contains(key), "{key} in\n{text}");
        }
        assert!(!text.contains('@'), "a placeholder is left:\n{text}");
    }

    #[test]
    fn a_prefix_from_the_environment_and_a_percent_in_the_name_are_carried_safely() {
        let mut unit = unit_of("smoke.toml");
        unit.prefix_override = Some("cell2".into());
        unit.graph_name = "100% smoke".into();
        let text = unit.render();
        assert_eq!(value(&text, "Environment"), "DEFTGRIP_PREFIX=cell2");
        assert!(
            value(&text, "Description").starts_with("deftgrip graph 100%% smoke"),
            "{text}"
        );
    }

    #[test]
    fn the_stop_timeout_follows_the_supervisors_grace_and_a_graph_without_priorities_gets_99() {
        let source = r#"
[graph]
name = "quiet"
prefix = "quiet"

[[process]]
name = "supervisor"
kind = "supervisor"
[process.params]
stop_grace_ms = 3500

[[process]]
name = "producer"
kind = "smoke-producer"
period = "10 ms"
outputs = ["smoke/ping"]
"#;
        let g = Graph::parse(Path::new("quiet.toml"), source, None, 2).unwrap();
        assert_eq!(highest_priority(&g), 99);
        let plan = supervisor::Plan::new(&g).unwrap();
        let unit = Unit {
            processes: plan.processes.len(),
            stop_grace_ms: plan.settings.stop_grace_ms,
            ..unit_of("smoke.toml")
        };
        // One process: 3.5 s rounds up to 4 s.
        assert_eq!(unit.stop_timeout_s(), 4 + STOP_MARGIN_S);
    }

    #[test]
    fn device_units_are_escaped_as_systemd_escapes_paths() {
        assert_eq!(device_unit("/dev/ttyUSB0"), "dev-ttyUSB0.device");
        assert_eq!(
            device_unit("/dev/serial/by-id/usb-tactile-board-if00"),
            "dev-serial-by\\x2did-usb\\x2dtactile\\x2dboard\\x2dif00.device"
        );
        assert_eq!(device_unit("/dev/a b"), "dev-a\\x20b.device");
    }

    #[test]
    fn unit_names_get_their_suffix_and_bad_ones_are_refused_with_what_is_accepted() {
        assert_eq!(unit_name(Some("cell"), "x").unwrap(), "cell.service");
        assert_eq!(
            unit_name(Some("cell.service"), "x").unwrap(),
            "cell.service"
        );
        let e = unit_name(None, "my cell").unwrap_err().to_string();
        assert!(e.contains("\"deftgrip-my cell.service\""), "{e}");
        assert!(e.contains("--name NAME"), "{e}");
        let e = unit_name(Some("a/b"), "x").unwrap_err().to_string();
        assert!(e.starts_with("--name \"a/b.service\""), "{e}");
    }

    #[test]
    fn paths_a_unit_file_would_have_to_escape_are_refused() {
        check_unit_path(Path::new("/opt/deftgrip-1.0/bin"), "--bin-dir").unwrap();
        let e = check_unit_path(Path::new("/home/a b/bin"), "--bin-dir")
            .unwrap_err()
            .to_string();
        assert!(e.contains("contains ' '"), "{e}");
        assert!(check_unit_path(Path::new("/srv/100%"), "--working-dir").is_err());
    }

    #[test]
    fn access_follows_the_owner_group_and_other_bits() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("f");
        std::fs::write(&file, b"").unwrap();
        std::fs::set_permissions(&file, std::fs::Permissions::from_mode(0o640)).unwrap();
        let meta = std::fs::metadata(&file).unwrap();
        let owner = User {
            name: "o".into(),
            uid: meta.uid(),
            gids: vec![],
            groups: vec![],
        };
        let member = User {
            name: "m".into(),
            uid: meta.uid() + 1,
            gids: vec![meta.gid()],
            groups: vec![],
        };
        let stranger = User {
            name: "s".into(),
            uid: meta.uid() + 2,
            gids: vec![meta.gid() + 1],
            groups: vec![],
        };
        let root = User {
            name: "root".into(),
            uid: 0,
            gids: vec![0],
            groups: vec![],
        };
        assert!(permitted(&owner, &meta, READ | WRITE));
        assert!(!permitted(&owner, &meta, EXECUTE));
        assert!(permitted(&member, &meta, READ));
        assert!(!permitted(&member, &meta, WRITE));
        assert!(!permitted(&stranger, &meta, READ));
        assert!(permitted(&root, &meta, READ | WRITE));
        assert!(!permitted(&root, &meta, EXECUTE), "nobody may run it");
    }

    #[test]
    fn the_udev_rules_give_serial_ttys_to_dialout_and_set_the_ftdi_latency_timer() {
        let rules: Vec<&str> = UDEV_RULES
            .lines()
            .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
            .collect();
        assert_eq!(rules.len(), 2, "{rules:?}");
        assert!(rules[0].starts_with("SUBSYSTEM==\"tty\""), "{}", rules[0]);
        assert!(rules[0].contains("GROUP=\"dialout\", MODE=\"0660\""));
        for part in [
            "SUBSYSTEM==\"usb-serial\"",
            "ATTRS{idVendor}==\"0403\"",
            "ATTR{latency_timer}=\"1\"",
        ] {
            assert!(rules[1].contains(part), "{part} missing in {}", rules[1]);
        }
    }
}
