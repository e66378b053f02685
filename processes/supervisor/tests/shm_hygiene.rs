//! Shared-memory hygiene at the start of a graph: every file and folder of a fresh prefix is
//! owner-only while the graph runs, the processes of the graph run with the supervisor's
//! umask (077), and a second, different graph on a prefix in use is refused at start with a
//! message that names the graph running there. Time bounds only stop hung tests.

mod cell;
mod common;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::{Cell, signal, smoke, wait_for};

const LIMIT: Duration = Duration::from_secs(90);

/// The `Umask:` of `/proc/<pid>/status`.
fn umask_of(pid: u32) -> Option<u32> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("Umask:"))?;
    u32::from_str_radix(line.split_whitespace().nth(1)?, 8).ok()
}

#[test]
fn every_file_and_folder_of_a_fresh_prefix_is_owner_only_while_the_graph_runs() {
    let cell = Cell::new("hygiene", LIMIT);
    assert!(
        cell::graph_files(&cell.prefix).is_empty(),
        "the prefix is not fresh"
    );
    // Watches the prefix's files, the iceoryx2 folder and its folders for nodes and services
    // as fast as it can, from before the supervisor starts until it has stopped; for each
    // path seen open to group or others, the last time it was.
    let stop = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (prefix, stop) = (cell.prefix.clone(), stop.clone());
        std::thread::spawn(move || {
            let root = runtime::per_user::ipc_root().unwrap();
            let mut open = std::collections::BTreeMap::new();
            let mut seen = std::collections::BTreeSet::new();
            while !stop.load(Ordering::Relaxed) {
                let folders = cell::ipc_folders()
                    .into_iter()
                    .filter(|(p, _)| p == &root || p.parent() == Some(root.as_path()));
                for (path, mode) in cell::graph_files(&prefix).into_iter().chain(folders) {
                    if mode & 0o077 != 0 {
                        open.insert(path.clone(), (mode, Instant::now()));
                    }
                    seen.insert(path);
                }
            }
            (open, seen)
        })
    };
    let g = cell.graph(
        "smoke.toml",
        &smoke(300, "max_age = \"20 ms\"", "50 ms", ""),
    );
    let mut sup = cell.supervisor(&g, "run", &["--quiet-summary"]);
    // The supervisor prints START once its own node exists and the prefix's files are
    // owner-only, before any process of the graph starts.
    let until = Instant::now() + Duration::from_secs(20);
    while !std::fs::read_to_string(cell.path("run.out")).is_ok_and(|o| o.contains("START ")) {
        assert!(Instant::now() < until, "no START: {}", cell.stderr("run"));
        std::thread::sleep(Duration::from_millis(1));
    }
    let started = Instant::now();
    // The processes of the graph inherit the supervisor's umask.
    for name in ["producer", "consumer"] {
        let pid = cell.pid_of("run", name);
        assert_eq!(umask_of(pid), Some(0o077), "{name} (pid {pid})");
    }
    let status = wait_for(&mut sup, Duration::from_secs(60)).expect("the supervisor ended");
    assert!(status.success(), "{}", cell.stderr("run"));
    stop.store(true, Ordering::Relaxed);
    let (open, seen) = watcher.join().unwrap();
    let name = runtime::node::file_prefix(&cell.prefix);
    let files = seen
        .iter()
        .filter(|p| {
            p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with(&name))
        })
        .count();
    assert!(
        seen.iter()
            .any(|p| p.to_string_lossy().ends_with(".global_mgmt")),
        "the watcher never saw the prefix's node counter: {seen:?}"
    );
    assert!(
        files >= 10,
        "the watcher saw only {files} files of the prefix"
    );
    // iceoryx2 opens its node counter to everyone right after creating it (an explicit
    // chmod, which no umask stops); the supervisor narrows it before it says START. Nothing
    // else is ever open, and nothing at all once the graph's processes run.
    let open: Vec<String> = open
        .iter()
        .filter(|(p, (_, last))| !p.to_string_lossy().ends_with(".global_mgmt") || *last >= started)
        .map(|(p, (m, _))| format!("{} {m:o}", p.display()))
        .collect();
    assert!(
        open.is_empty(),
        "open to group or others while the graph ran: {open:#?}"
    );
    // The run folder's files too.
    for e in std::fs::read_dir(cell.path("run")).unwrap().flatten() {
        use std::os::unix::fs::MetadataExt;
        let mode = e.metadata().unwrap().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "{} is {mode:o}", e.path().display());
    }
}

#[test]
fn a_second_graph_on_a_prefix_in_use_is_refused_with_the_name_of_the_first() {
    let cell = Cell::new("twograph", LIMIT);
    let first = cell.graph("first.toml", &smoke(100_000, "", "50 ms", ""));
    // Another graph: other process names and another supervisor name, so that neither "already
    // running" nor "another supervisor" applies; only the prefix is shared.
    let other = smoke(100_000, "", "50 ms", "")
        .replace("name = \"producer\"", "name = \"producer_b\"")
        .replace("name = \"consumer\"", "name = \"consumer_b\"")
        .replace("name = \"smoke\"", "name = \"smoke_b\"")
        + "\n[[process]]\nname = \"supervisor_b\"\nkind = \"supervisor\"\noutputs = [\"supervisor/order\", \"supervisor/violation\"]\n";
    let second = cell.graph("second.toml", &other);
    let mut a = cell.supervisor(&first, "a", &["--quiet-summary"]);
    let producer = cell.pid_of("a", "producer");
    let mut b = cell.supervisor(&second, "b", &["--quiet-summary"]);
    let status = wait_for(&mut b, Duration::from_secs(20)).expect("the second supervisor ended");
    let stderr = cell.stderr("b");
    assert_eq!(status.code(), Some(4), "{stderr}");
    let first_path = std::fs::canonicalize(&first).unwrap();
    assert!(
        stderr.contains(&format!(
            "is in use by another graph: {} runs process",
            first_path.display()
        )),
        "{stderr}"
    );
    assert!(stderr.contains("give this one its own prefix"), "{stderr}");
    assert!(
        cell.events_of("b", "started", None).is_empty(),
        "the second graph started something"
    );
    // With a supervisor of the same name, the message still names the other graph.
    let third = cell.graph(
        "third.toml",
        &smoke(100_000, "", "50 ms", "").replace("name = \"smoke\"", "name = \"smoke_c\""),
    );
    let mut c = cell.supervisor(&third, "c", &["--quiet-summary"]);
    let status = wait_for(&mut c, Duration::from_secs(20)).expect("the third supervisor ended");
    let stderr = cell.stderr("c");
    assert_eq!(status.code(), Some(4), "{stderr}");
    assert!(stderr.contains("is in use by another graph"), "{stderr}");
    // The first graph runs on, untouched.
    assert!(common::alive(producer));
    signal(a.id(), libc::SIGTERM);
    assert!(wait_for(&mut a, Duration::from_secs(30)).is_some());
}

#[test]
fn an_iceoryx2_config_in_the_working_folder_refuses_the_start_unless_given_explicitly() {
    let cell = Cell::new("ioxcfg", LIMIT);
    let g = cell.graph("smoke.toml", &smoke(50, "", "50 ms", ""));
    let work = cell.path("work");
    std::fs::create_dir_all(work.join("config")).unwrap();
    // What would move the graph's files elsewhere and under another name.
    std::fs::write(
        work.join("config/iceoryx2.toml"),
        "[global]\nroot-path = \"/tmp/dg-elsewhere/\"\nprefix = \"elsewhere_\"\n",
    )
    .unwrap();
    let run = |name: &str, extra: &[&str]| {
        let out = std::process::Command::new(common::SUPERVISOR)
            .arg("--graph")
            .arg(&g)
            .arg("--run-dir")
            .arg(cell.path(name))
            .arg("--quiet-summary")
            .args(extra)
            .current_dir(&work)
            .env("DEFTGRIP_PREFIX", &cell.prefix)
            .env("DEFTGRIP_BIN_DIR", common::bin_dir())
            .stdin(std::process::Stdio::null())
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).to_string(),
        )
    };
    let (code, stderr) = run("refused", &[]);
    assert_eq!(code, Some(2), "{stderr}");
    let found = std::fs::canonicalize(work.join("config/iceoryx2.toml")).unwrap();
    assert!(
        stderr.contains(&format!("iceoryx2 would read {}", found.display())),
        "{stderr}"
    );
    assert!(stderr.contains("--iceoryx2-config"), "{stderr}");
    assert!(
        cell::graph_files(&cell.prefix).is_empty(),
        "the refused start created files"
    );
    // Another file than the one iceoryx2 reads is refused too: it could not be honoured.
    let other = cell.path("other.toml");
    std::fs::write(&other, "").unwrap();
    let (code, stderr) = run("other", &["--iceoryx2-config", other.to_str().unwrap()]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(stderr.contains("not this file"), "{stderr}");
    // Accepted explicitly, the graph runs, and its files stay in this user's iceoryx2 folder
    // under the graph's prefix.
    let (code, stderr) = run("accepted", &["--iceoryx2-config", "config/iceoryx2.toml"]);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(!std::path::Path::new("/tmp/dg-elsewhere").exists());
    let s: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(cell.path("accepted").join("summary.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(s["stop_reason"], "the job is done", "{s}");
}
