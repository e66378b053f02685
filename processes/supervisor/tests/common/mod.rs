//! What the supervisor's integration tests share: a prefix and a temp folder per test, graph
//! files, the supervisor binary, the event log, and a watchdog that SIGKILLs every process
//! carrying the test's prefix in its environment when the test ends or hangs.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

pub const SUPERVISOR: &str = env!("CARGO_BIN_EXE_deftgrip-supervisor");

/// The folder with every process binary (the supervisor's, where cargo puts all of them).
pub fn bin_dir() -> PathBuf {
    let dir = Path::new(SUPERVISOR).parent().unwrap().to_path_buf();
    for b in ["deftgrip-smoke-producer", "deftgrip-smoke-consumer"] {
        assert!(
            dir.join(b).is_file(),
            "{b} is not built in {}: run `cargo build -p deftgrip-smoke` (CI builds every binary first)",
            dir.display()
        );
    }
    dir
}

/// Pids of every process whose environment has `DEFTGRIP_PREFIX=<prefix>`.
pub fn pids_with_prefix(prefix: &str) -> Vec<u32> {
    let needle = format!("DEFTGRIP_PREFIX={prefix}\0");
    let me = std::process::id();
    let mut pids = Vec::new();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return pids;
    };
    for e in dir.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == me {
            continue;
        }
        if let Ok(env) = std::fs::read(format!("/proc/{pid}/environ"))
            && env.windows(needle.len()).any(|w| w == needle.as_bytes())
        {
            pids.push(pid);
        }
    }
    pids
}

/// SIGKILLs every process of the prefix, twice, to catch one forked in between.
pub fn kill_prefix(prefix: &str) {
    for _ in 0..2 {
        for pid in pids_with_prefix(prefix) {
            signal(pid, libc::SIGKILL);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn signal(pid: u32, sig: i32) -> bool {
    runtime::spawn::signal(pid, sig)
}

/// `true` while `pid` exists and is not a zombie.
pub fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        s.rsplit_once(')')
            .is_some_and(|(_, r)| !r.trim_start().starts_with('Z'))
    })
}

/// One test's world.
pub struct Cell {
    pub prefix: String,
    pub dir: tempfile::TempDir,
    done: Arc<AtomicBool>,
}

impl Cell {
    /// A fresh prefix and folder; every process of the prefix is killed after `limit`.
    pub fn new(name: &str, limit: Duration) -> Cell {
        let prefix = format!("sv_{name}_{}", std::process::id());
        let done = Arc::new(AtomicBool::new(false));
        let (p, d) = (prefix.clone(), done.clone());
        std::thread::spawn(move || {
            let until = Instant::now() + limit;
            while Instant::now() < until {
                if d.load(Ordering::Relaxed) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            eprintln!("watchdog: test {p} ran over {limit:?}; killing its processes");
            kill_prefix(&p);
        });
        Cell {
            prefix,
            dir: tempfile::tempdir().unwrap(),
            done,
        }
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Writes a graph file.
    pub fn graph(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    /// Starts the supervisor with `--graph graph --run-dir <dir>/<run>` and extra args; its
    /// output goes to `<run>.out` and `<run>.err`.
    pub fn supervisor(&self, graph: &Path, run: &str, extra: &[&str]) -> Child {
        self.supervisor_env(graph, run, extra, &[])
    }

    /// [`Cell::supervisor`] with more environment variables, which the graph's processes
    /// inherit (e.g. the runtime's fault-injection switch).
    pub fn supervisor_env(
        &self,
        graph: &Path,
        run: &str,
        extra: &[&str],
        env: &[(&str, &str)],
    ) -> Child {
        let out = std::fs::File::create(self.path(&format!("{run}.out"))).unwrap();
        let err = std::fs::File::create(self.path(&format!("{run}.err"))).unwrap();
        Command::new(SUPERVISOR)
            .arg("--graph")
            .arg(graph)
            .arg("--run-dir")
            .arg(self.path(run))
            .args(extra)
            .env("DEFTGRIP_PREFIX", &self.prefix)
            .env("DEFTGRIP_BIN_DIR", bin_dir())
            .envs(env.iter().copied())
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap()
    }

    /// The event log of run `run`.
    pub fn events(&self, run: &str) -> Vec<serde_json::Value> {
        std::fs::read_to_string(self.path(run).join("events.jsonl"))
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// Events of `run` with `what`, optionally for `process`.
    pub fn events_of(
        &self,
        run: &str,
        what: &str,
        process: Option<&str>,
    ) -> Vec<serde_json::Value> {
        self.events(run)
            .into_iter()
            .filter(|e| e["what"] == what && process.is_none_or(|p| e["process"] == p))
            .collect()
    }

    /// Waits until `run`'s log has an event `what` (of `process`), at most `limit`.
    pub fn wait_event(
        &self,
        run: &str,
        what: &str,
        process: Option<&str>,
        limit: Duration,
    ) -> serde_json::Value {
        let until = Instant::now() + limit;
        loop {
            if let Some(e) = self.events_of(run, what, process).into_iter().next() {
                return e;
            }
            assert!(
                Instant::now() < until,
                "no event \"{what}\" of {process:?} within {limit:?}; log: {:#?}",
                self.events(run)
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// The pid in the first `started` (or `attached`) event of `process`.
    pub fn pid_of(&self, run: &str, process: &str) -> u32 {
        let e = self.wait_event(run, "started", Some(process), Duration::from_secs(10));
        e["detail"]
            .as_str()
            .unwrap()
            .trim_start_matches("pid ")
            .parse()
            .unwrap()
    }

    /// The summary of `run`.
    pub fn summary(&self, run: &str) -> serde_json::Value {
        let text = std::fs::read_to_string(self.path(run).join("summary.json"))
            .unwrap_or_else(|e| panic!("no summary.json in {run}: {e}"));
        serde_json::from_str(&text).unwrap()
    }

    /// Text the supervisor printed on standard error in `run`.
    pub fn stderr(&self, run: &str) -> String {
        std::fs::read_to_string(self.path(&format!("{run}.err"))).unwrap_or_default()
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Relaxed);
        kill_prefix(&self.prefix);
        // Everything of the prefix is dead: what a kill left half-created goes first.
        runtime::node::remove_unfinished_services(&self.prefix, Duration::ZERO);
        // A SIGKILL in the middle of a service's creation can leave an empty segment that
        // iceoryx2's stale-node clean-up waits on without end (removed above); the clean-up is
        // bounded all the same, as the supervisor's is.
        if runtime::node::cleanup_dead_nodes_within(&self.prefix, Duration::from_secs(10))
            == runtime::node::Cleanup::Stuck
        {
            eprintln!(
                "cleaning the dead nodes of prefix {} did not finish within 10 s (a service left half-removed by a kill)",
                self.prefix
            );
        }
        runtime::node::remove_unfinished_services(&self.prefix, Duration::ZERO);
        // What iceoryx2 keeps of a prefix after its last node (its node counter), and whatever
        // a kill left that the clean-up could not take.
        runtime::node::remove_graph_files(&self.prefix);
    }
}

/// Waits for `child` at most `limit`; its exit status, `None` when it did not end.
pub fn wait_for(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let until = Instant::now() + limit;
    while Instant::now() < until {
        if let Ok(Some(s)) = child.try_wait() {
            return Some(s);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// The smoke graph with `count` samples; `extra` is appended (more processes, chains).
pub fn smoke(count: u64, consumer_max_age: &str, chain_budget: &str, extra: &str) -> String {
    format!(
        r#"
[graph]
name = "smoke"
prefix = "unused"

[[process]]
name = "producer"
kind = "smoke-producer"
period = "10 ms"
deadline = "5 ms"
outputs = ["smoke/ping"]
[[process.input]]
service = "smoke/pong"
max_age = "50 ms"
[process.params]
count = {count}
token = 4242

[[process]]
name = "consumer"
kind = "smoke-consumer"
trigger = "smoke/ping"
deadline = "100 ms"
outputs = ["smoke/pong"]
[[process.input]]
service = "smoke/ping"
{consumer_max_age}
[process.params]
count = {count}
echo = true
token = 4242

[[chain]]
name = "ping → echo"
from = "smoke/ping"
to = "smoke/pong"
budget = "{chain_budget}"
on_miss = "safe_state"
{extra}
"#
    )
}
