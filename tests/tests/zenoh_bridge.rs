//! The zenoh bridge end to end, as a food line would use it: two simulated cells (two graph
//! files, two prefixes, two cell names) bridge their topics to a zenoh router on 127.0.0.1,
//! and a station attaches from other processes:
//!
//! - `deftgrip fleet --zenoh` lists both cells with their phase, and `deftgrip top --zenoh
//!   --cell` draws one of them;
//! - `deftgrip ctl --zenoh` pauses and resumes a cell with the cell's key, and is refused
//!   without it or with another key;
//! - `deftgrip record --zenoh` writes one MCAP per cell, and `deftgrip replay` recomputes a
//!   cell's `slip/state` from the station's file bit for bit;
//! - the router is killed and started again, then one cell's bridge is killed, during the
//!   picks: every pick still ends placed and undamaged (world truth), the bridge says it
//!   reconnected, the supervisor restarted the killed bridge, and no slip response misses its
//!   budget.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use deftgrip_tests::{bin, free_port, repo_root, sim_cell_variant, unique_prefix};

/// Picks of each cell: enough that the router's and the bridge's deaths below fall among them.
const PICKS: usize = 3;

/// The simulated cell with boiled eggs, bridged as `cell` to `endpoint`, without the
/// local recorder and the live view (two cells and a station share two cores here).
fn cell_graph(dir: &Path, cell: &str, endpoint: &str, key: Option<&Path>) -> PathBuf {
    let base = sim_cell_variant(
        dir,
        &format!("{cell}-base.toml"),
        |kind, params| match kind {
            "world" => {
                params.insert(
                    "objects".into(),
                    toml::Value::Array(vec![
                        "boiled_egg_a".into(),
                        "boiled_egg_b".into(),
                        "boiled_egg_a".into(),
                    ]),
                );
            }
            "grasp" => {
                params.insert("picks".into(), toml::Value::Integer(PICKS as i64));
            }
            "bridge" => {
                params.insert("cell".into(), cell.into());
                params.insert("connect".into(), toml::Value::Array(vec![endpoint.into()]));
                if let Some(k) = key {
                    params.insert("remote_ctl".into(), true.into());
                    params.insert("ctl_key_file".into(), k.display().to_string().into());
                }
            }
            _ => {}
        },
    );
    let mut graph: toml::Table = toml::from_str(&std::fs::read_to_string(&base).unwrap()).unwrap();
    // line-a senses by touch alone, without camera and vision: two full cells, a router and
    // the station's tools on two cores stall the world's physics by a third of a second at
    // times, which drops eggs that the bridge has nothing to do with. line-b keeps the camera,
    // so frames cross the bridge.
    let light = key.is_some();
    let processes = graph["process"].as_array_mut().unwrap();
    processes.retain(|p| {
        let kind = p["kind"].as_str().unwrap_or_default();
        let dropped =
            matches!(kind, "recorder" | "live") || (light && matches!(kind, "camera" | "vision"));
        !dropped
    });
    if light {
        let published: Vec<String> = processes
            .iter()
            .filter_map(|p| p.get("outputs").and_then(|o| o.as_array()))
            .flatten()
            .filter_map(|o| o.as_str().map(String::from))
            .collect();
        for p in processes.iter_mut() {
            let p = p.as_table_mut().unwrap();
            if p["kind"].as_str() == Some("grasp") {
                p["params"]
                    .as_table_mut()
                    .unwrap()
                    .insert("sensing".into(), "tactile".into());
            }
            if let Some(inputs) = p.get_mut("input").and_then(|i| i.as_array_mut()) {
                inputs.retain(|i| {
                    let service = i["service"].as_str().unwrap_or_default();
                    published.iter().any(|o| o == service) || service.starts_with("world/")
                });
            }
        }
        graph["chain"]
            .as_array_mut()
            .unwrap()
            .retain(|c| c["from"].as_str() != Some("camera/frame"));
    }
    let path = dir.join(format!("{cell}.toml"));
    std::fs::write(&path, toml::to_string(&graph).unwrap()).unwrap();
    path
}

fn deftgrip(args: &[&str]) -> Output {
    Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "status {:?}\n--- stdout\n{}\n--- stderr\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// The router, started on `port` and answering.
fn router(port: u16) -> Child {
    let mut child = Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .args(["router", "--listen", &format!("tcp/127.0.0.1:{port}")])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert!(line.contains("listening"), "the router said {line:?}");
    child
}

/// `deftgrip run` of `graph` under `prefix`, into `run_dir`.
fn run_cell(graph: &Path, prefix: &str, run_dir: &Path) -> Child {
    Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .args(["run", "--timeout-s", "200", "--graph"])
        .arg(graph)
        .arg("--run-dir")
        .arg(run_dir)
        .env("DEFTGRIP_PREFIX", prefix)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The row of `cell` in a fleet table, split into its columns.
fn fleet_row(table: &str, cell: &str) -> Option<Vec<String>> {
    table
        .lines()
        .find(|l| l.starts_with(&format!("| {cell} |")))
        .map(|l| l.split('|').map(|c| c.trim().to_string()).collect())
}

/// Polls `deftgrip fleet` until `ok` holds for its table, for at most `limit`.
fn fleet_until(endpoint: &str, limit: Duration, ok: impl Fn(&str) -> bool) -> String {
    let until = Instant::now() + limit;
    loop {
        let out = deftgrip(&["fleet", "--zenoh", endpoint, "--snapshot-s", "1.5"]);
        let table = String::from_utf8_lossy(&out.stdout).into_owned();
        if out.status.success() && ok(&table) {
            return table;
        }
        assert!(
            Instant::now() < until,
            "the fleet never showed what was expected:\n{}",
            text(&out)
        );
    }
}

/// Pids of the processes whose command line has every one of `words`.
fn pids_with(words: &[&str]) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let cmd = String::from_utf8_lossy(&cmd).replace('\0', " ");
        if words.iter().all(|w| cmd.contains(w)) {
            out.push(pid);
        }
    }
    out
}

fn signal(pid: u32, sig: libc::c_int) {
    assert!(
        runtime::spawn::signal(pid, sig),
        "kill {pid}: {}",
        std::io::Error::last_os_error()
    );
}

fn ctl(endpoint: &str, verb: &str, key: Option<&Path>) -> Output {
    let mut args = vec!["ctl", verb, "--zenoh", endpoint, "--cell", "line-a"];
    let key = key.map(|k| k.display().to_string());
    if let Some(k) = &key {
        args.extend(["--key-file", k.as_str()]);
    }
    deftgrip(&args)
}

/// Waits for `child` and returns its output, killing it past `limit`.
fn finish(mut child: Child, limit: Duration) -> Output {
    let until = Instant::now() + limit;
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > until {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    child.wait_with_output().unwrap()
}

/// Every pick of the run placed and undamaged, none late on the slip response.
fn assert_picks_held(run_dir: &Path, out: &Output) {
    assert!(out.status.success(), "deftgrip run failed\n{}", text(out));
    let picks: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("picks.json")).unwrap())
            .unwrap();
    let rows = picks.as_array().unwrap();
    assert_eq!(rows.len(), PICKS, "{}", text(out));
    for r in rows {
        assert_eq!(r["success"], true, "{r}\n{}", text(out));
        assert_eq!(r["damaged"], false, "{r}\n{}", text(out));
        assert_eq!(r["budget_misses"], 0, "{r}\n{}", text(out));
    }
}

/// Removes what the graphs under these prefixes left in shared memory, also when an assertion
/// fails half-way.
struct ShmCleanup(Vec<String>);

impl Drop for ShmCleanup {
    fn drop(&mut self) {
        for prefix in &self.0 {
            runtime::node::remove_graph_files(prefix);
        }
    }
}

#[test]
fn two_cells_are_watched_recorded_and_commanded_from_a_station_through_a_router() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let key = dir.path().join("line-a.key");
    std::fs::write(&key, "line-a-key-0123456789abcdef\n").unwrap();
    std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let wrong = dir.path().join("other.key");
    std::fs::write(&wrong, "not-the-key-of-line-a-at-all\n").unwrap();
    std::fs::set_permissions(&wrong, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
    let graph_a = cell_graph(dir.path(), "line-a", &endpoint, Some(&key));
    let graph_b = cell_graph(dir.path(), "line-b", &endpoint, None);
    let (prefix_a, prefix_b) = (unique_prefix("zba"), unique_prefix("zbb"));
    let _cleanup = ShmCleanup(vec![prefix_a.clone(), prefix_b.clone()]);
    let (run_a, run_b) = (dir.path().join("run-a"), dir.path().join("run-b"));
    let station = dir.path().join("station");

    let mut router_1 = router(port);
    let recorder = Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .args(["record", "--zenoh", &endpoint, "--out"])
        .arg(&station)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let cell_a = run_cell(&graph_a, &prefix_a, &run_a);
    // Staggered: two cells starting at the same moment on two cores starve each other.
    std::thread::sleep(Duration::from_secs(3));
    let cell_b = run_cell(&graph_b, &prefix_b, &run_b);

    // The fleet sees both cells and their phases.
    let table = fleet_until(&endpoint, Duration::from_secs(60), |t| {
        ["line-a", "line-b"].iter().all(|c| {
            fleet_row(t, c).is_some_and(|r| r.len() > 3 && r[3] != "–" && r[2] == "sim-cell")
        })
    });
    println!("{table}");

    // top draws one cell from the graph its bridge sent.
    let top = deftgrip(&[
        "top",
        "--zenoh",
        &endpoint,
        "--cell",
        "line-b",
        "--snapshot-s",
        "2",
    ]);
    let screen = String::from_utf8_lossy(&top.stdout);
    assert!(top.status.success(), "{}", text(&top));
    assert!(
        screen.contains(&format!("prefix \"{prefix_b}\"")),
        "{}",
        text(&top)
    );
    for process in ["slip", "grasp", "actuator", "bridge"] {
        assert!(
            screen
                .lines()
                .any(|l| l.contains(&format!("│{process} ")) && l.contains("running")),
            "{process} is not shown running:\n{screen}"
        );
    }

    // Remote commands: refused without the key and with another one, done with it.
    let refused = ctl(&endpoint, "pause", None);
    assert_eq!(refused.status.code(), Some(1), "{}", text(&refused));
    assert!(
        String::from_utf8_lossy(&refused.stdout).contains("refused by the bridge"),
        "{}",
        text(&refused)
    );
    let refused = ctl(&endpoint, "pause", Some(&wrong));
    assert_eq!(refused.status.code(), Some(1), "{}", text(&refused));
    let paused = ctl(&endpoint, "pause", Some(&key));
    assert_eq!(paused.status.code(), Some(0), "{}", text(&paused));
    assert!(
        String::from_utf8_lossy(&paused.stdout).contains("accepted by the supervisor"),
        "{}",
        text(&paused)
    );
    fleet_until(&endpoint, Duration::from_secs(20), |t| {
        fleet_row(t, "line-a").is_some_and(|r| r[3] == "SafeHold")
    });
    let resumed = ctl(&endpoint, "resume", Some(&key));
    assert_eq!(resumed.status.code(), Some(0), "{}", text(&resumed));

    // The station's files, up to here (the router's death below leaves gaps in them).
    signal(recorder.id(), libc::SIGTERM);
    let recorded = finish(recorder, Duration::from_secs(30));
    assert!(recorded.status.success(), "{}", text(&recorded));
    for cell in ["line-a", "line-b"] {
        assert!(
            station.join(format!("{cell}-000.mcap")).is_file(),
            "{}",
            text(&recorded)
        );
    }
    let json = dir.path().join("replay.json");
    let replay = Command::new(bin("deftgrip"))
        .current_dir(repo_root())
        .arg("replay")
        .arg(station.join("line-b-000.mcap"))
        .arg("--no-vision")
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(replay.status.success(), "{}", text(&replay));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let slip = report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["topic"] == "slip/state")
        .unwrap_or_else(|| panic!("no slip/state in {report}"));
    let compared = slip["compared"].as_u64().unwrap();
    assert!(compared > 100, "{slip}\n{}", text(&replay));
    assert_eq!(
        slip["exact"].as_u64(),
        Some(compared),
        "{slip}\n{}",
        text(&replay)
    );

    // The router dies and comes back; then line-b's bridge is killed.
    router_1.kill().unwrap();
    router_1.wait().unwrap();
    std::thread::sleep(Duration::from_secs(3));
    let mut router_2 = router(port);
    let until = Instant::now() + Duration::from_secs(30);
    while !std::fs::read_to_string(run_b.join("bridge.log"))
        .unwrap_or_default()
        .contains("reconnected")
    {
        assert!(
            Instant::now() < until,
            "line-b's bridge never said it reconnected:\n{}",
            std::fs::read_to_string(run_b.join("bridge.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let graph_b_arg = graph_b.display().to_string();
    let bridges = pids_with(&["deftgrip-bridge", &graph_b_arg]);
    assert_eq!(bridges.len(), 1, "line-b's bridge: {bridges:?}");
    signal(bridges[0], libc::SIGKILL);

    let mut cell_b = cell_b;
    assert!(
        cell_b.try_wait().unwrap().is_none(),
        "line-b had finished before its bridge was killed: the test shows nothing"
    );

    let out_a = finish(cell_a, Duration::from_secs(240));
    let out_b = finish(cell_b, Duration::from_secs(240));
    let _ = router_2.kill();
    let _ = router_2.wait();
    assert_picks_held(&run_a, &out_a);
    assert_picks_held(&run_b, &out_b);
    let events = std::fs::read_to_string(run_b.join("events.jsonl")).unwrap();
    assert!(
        events
            .lines()
            .any(|l| l.contains("\"process\":\"bridge\"") && l.contains("\"what\":\"died\"")),
        "the supervisor did not see line-b's bridge die:\n{events}"
    );
    let log = std::fs::read_to_string(run_b.join("bridge.log")).unwrap();
    assert!(
        log.matches(" INFO bridging ").count() >= 2,
        "the bridge was not started again:\n{log}"
    );
}
