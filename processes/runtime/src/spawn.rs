//! Starting the processes of a graph as children, watching them, and stopping them.
//!
//! `deftgrip run` uses it directly for the first graphs; the supervisor takes it over: it owns
//! a [`Children`] set and adds reaping, restarts and safe states around it.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use crate::RuntimeError;
use crate::graph::{Graph, PREFIX_ENV, ProcessSpec};

/// Environment variable naming the folder with the process binaries.
pub const BIN_DIR_ENV: &str = "DEFTGRIP_BIN_DIR";

/// The binary that runs a process of kind `kind`.
pub fn binary_name(kind: &str) -> String {
    format!("deftgrip-{kind}")
}

/// Where the process binaries are: [`BIN_DIR_ENV`] when set, else beside the running
/// executable (cargo puts every binary of the workspace in one folder).
pub fn bin_dir() -> PathBuf {
    if let Ok(dir) = std::env::var(BIN_DIR_ENV) {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().unwrap_or_default();
    let dir = exe.parent().map(Path::to_path_buf).unwrap_or_default();
    // Test executables live one level down, in target/<profile>/deps.
    if dir.ends_with("deps") {
        dir.parent().map(Path::to_path_buf).unwrap_or(dir)
    } else {
        dir
    }
}

/// A line a child printed, tagged with the process name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Line {
    /// Process that printed it.
    pub process: String,
    /// `true` for standard error.
    pub stderr: bool,
    /// The text, without the newline.
    pub text: String,
}

/// A running child of the graph.
#[derive(Debug)]
pub struct Running {
    /// Process name.
    pub name: String,
    /// The OS child.
    pub child: Child,
    /// When it was started.
    pub started: Instant,
}

/// The children of one graph. Dropping it kills every child that is still running.
#[derive(Debug)]
pub struct Children {
    running: BTreeMap<String, Running>,
    lines_tx: mpsc::Sender<Line>,
    lines_rx: mpsc::Receiver<Line>,
    bin_dir: PathBuf,
}

impl Children {
    /// An empty set whose binaries are found in `bin_dir`.
    pub fn new(bin_dir: PathBuf) -> Self {
        let (lines_tx, lines_rx) = mpsc::channel();
        Children {
            running: BTreeMap::new(),
            lines_tx,
            lines_rx,
            bin_dir,
        }
    }

    /// Starts `process` of `graph`: `deftgrip-<kind> --graph FILE --process NAME`, with the
    /// graph's prefix in the environment. Output lines are collected, see [`Children::lines`].
    pub fn spawn(&mut self, graph: &Graph, process: &ProcessSpec) -> Result<u32, RuntimeError> {
        let args = [
            std::ffi::OsString::from("--graph"),
            graph.path.clone().into_os_string(),
            "--process".into(),
            process.name.clone().into(),
        ];
        self.spawn_binary(
            &process.name,
            &binary_name(&process.kind),
            &args,
            &graph.prefix,
        )
    }

    /// Starts the binary `binary` (from the bin folder) as child `name` with `args` and the
    /// graph prefix in the environment.
    pub fn spawn_binary(
        &mut self,
        name: &str,
        binary: &str,
        args: &[std::ffi::OsString],
        prefix: &str,
    ) -> Result<u32, RuntimeError> {
        let exe = self.bin_dir.join(binary);
        if !exe.is_file() {
            return Err(RuntimeError::Spawn(format!(
                "process \"{name}\": binary {} not found (build the workspace first: cargo build --release)",
                exe.display()
            )));
        }
        let mut child = Command::new(&exe)
            .args(args)
            .env(PREFIX_ENV, prefix)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| {
                RuntimeError::Spawn(format!(
                    "process \"{name}\": cannot start {}: {e}",
                    exe.display()
                ))
            })?;
        let pid = child.id();
        let stdout: Option<Box<dyn std::io::Read + Send>> =
            child.stdout.take().map(|s| Box::new(s) as _);
        let stderr: Option<Box<dyn std::io::Read + Send>> =
            child.stderr.take().map(|s| Box::new(s) as _);
        for (stream, is_err) in [(stdout, false), (stderr, true)] {
            let Some(stream) = stream else { continue };
            let tx = self.lines_tx.clone();
            let name = name.to_string();
            std::thread::spawn(move || {
                for text in BufReader::new(stream).lines().map_while(Result::ok) {
                    if tx
                        .send(Line {
                            process: name.clone(),
                            stderr: is_err,
                            text,
                        })
                        .is_err()
                    {
                        break;
                    }
                }
            });
        }
        self.running.insert(
            name.to_string(),
            Running {
                name: name.to_string(),
                child,
                started: Instant::now(),
            },
        );
        Ok(pid)
    }

    /// Lines printed by the children since the last call.
    pub fn lines(&self) -> Vec<Line> {
        self.lines_rx.try_iter().collect()
    }

    /// Waits up to `timeout` for the next line.
    pub fn next_line(&self, timeout: Duration) -> Option<Line> {
        self.lines_rx.recv_timeout(timeout).ok()
    }

    /// Reaps children that have exited: their names and exit codes (`None` = killed by a
    /// signal).
    pub fn reap(&mut self) -> Vec<(String, Option<i32>)> {
        let mut exited = Vec::new();
        for (name, r) in &mut self.running {
            if let Ok(Some(status)) = r.child.try_wait() {
                exited.push((name.clone(), status.code()));
            }
        }
        for (name, _) in &exited {
            self.running.remove(name);
        }
        exited
    }

    /// Process ids of the running children.
    pub fn pids(&self) -> BTreeMap<String, u32> {
        self.running
            .iter()
            .map(|(n, r)| (n.clone(), r.child.id()))
            .collect()
    }

    /// `true` when no child is running.
    pub fn is_empty(&self) -> bool {
        self.running.is_empty()
    }

    /// Sends SIGTERM to every child, waits up to `grace`, then SIGKILLs the rest and reaps all.
    pub fn stop_all(&mut self, grace: Duration) -> Vec<(String, Option<i32>)> {
        for r in self.running.values() {
            signal(r.child.id(), libc::SIGTERM);
        }
        let until = Instant::now() + grace;
        let mut exited = Vec::new();
        while !self.running.is_empty() && Instant::now() < until {
            exited.extend(self.reap());
            std::thread::sleep(Duration::from_millis(10));
        }
        for (name, mut r) in std::mem::take(&mut self.running) {
            let _ = r.child.kill();
            let status = r.child.wait().ok().and_then(|s| s.code());
            exited.push((name, status));
        }
        exited
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        for r in self.running.values_mut() {
            let _ = r.child.kill();
            let _ = r.child.wait();
        }
    }
}

/// CPU time process `pid` has used, all its threads, in clock ticks (USER_HZ, 100 a second):
/// utime + stime of `/proc/<pid>/stat`; `None` when it is gone.
pub fn cpu_ticks(pid: u32) -> Option<u64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the command name, which is in parentheses and may hold spaces: the state
    // is field 3, utime field 14, stime field 15.
    let (_, rest) = stat.rsplit_once(')')?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// Sends `sig` to process `pid`; `false` when it does not exist.
pub fn signal(pid: u32, sig: i32) -> bool {
    // SAFETY: kill has no memory-safety preconditions; a wrong pid only fails with ESRCH.
    unsafe { libc::kill(pid as i32, sig) == 0 }
}
