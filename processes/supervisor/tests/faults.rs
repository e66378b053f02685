//! The supervisor on real processes: the smoke graph and one-behaviour fault fixtures, each
//! test under its own prefix with a watchdog. Time bounds only stop hung tests.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::{Cell, alive, kill_prefix, pids_with_prefix, signal, smoke, wait_for};
use runtime::{Input, Node};
use shm_types::{BudgetViolation, SafetyOrder, SafetyOrderKind, ViolationKind, service};

const LIMIT: Duration = Duration::from_secs(60);

/// A tactile-like fixture feeding the smoke consumer, plus the supervisor's settings.
fn fixture_graph(cell: &Cell, kind: &str, fault: &str, settings: &str) -> std::path::PathBuf {
    let marker = cell.path("marker");
    cell.graph(
        "g.toml",
        &format!(
            r#"
[graph]
name = "fixture"
prefix = "unused"

[[process]]
name = "supervisor"
kind = "supervisor"
outputs = ["supervisor/order", "supervisor/violation"]
[process.params]
{settings}

[[process]]
name = "sensor"
kind = "{kind}"
period = "10 ms"
outputs = ["smoke/ping"]
[process.params]
binary = "deftgrip-fixture"
fault = "{fault}"
after = 30
once_marker = "{}"

[[process]]
name = "consumer"
kind = "smoke-consumer"
trigger = "smoke/ping"
deadline = "100 ms"
[[process.input]]
service = "smoke/ping"
[process.params]
count = 1000000
idle_ms = 60000
"#,
            marker.display()
        ),
    )
}

fn orders(input: &Input<SafetyOrder>) -> Vec<SafetyOrderKind> {
    let mut v = Vec::new();
    while let Ok(Some(o)) = input.receive(runtime::monotonic_ns()) {
        v.push(SafetyOrderKind::try_from(o.order).unwrap());
    }
    v
}

#[test]
fn the_smoke_graph_runs_to_its_end_and_leaves_a_summary() {
    let cell = Cell::new("smoke", LIMIT);
    let g = cell.graph(
        "smoke.toml",
        &smoke(100, "max_age = \"20 ms\"", "50 ms", ""),
    );
    let mut sup = cell.supervisor(&g, "run", &[]);
    let status = wait_for(&mut sup, Duration::from_secs(30)).expect("supervisor ended");
    assert!(status.success(), "{}", cell.stderr("run"));
    let s = cell.summary("run");
    assert_eq!(s["stop_reason"], "the job is done");
    for p in s["processes"].as_array().unwrap() {
        assert_eq!(p["state"], "exited 0", "{p}");
        assert_eq!(p["restarts"], 0);
        // What the OS granted is reported per thread, whatever it was.
        assert!(!p["threads"].as_array().unwrap().is_empty(), "{p}");
        assert!(p["granted"].is_object(), "{p}");
    }
    let chain = &s["chains"][0];
    assert!(chain["count"].as_u64().unwrap() >= 90, "{chain}");
    assert!(chain["p50_us"].as_f64().unwrap() > 0.0);
    assert!(chain["max_us"].as_f64().unwrap() >= chain["p99_us"].as_f64().unwrap());
    let md = std::fs::read_to_string(cell.path("run").join("summary.md")).unwrap();
    assert!(md.contains("| ping → echo | "), "{md}");
    // Each process wrote its output into the run folder.
    let consumer = std::fs::read_to_string(cell.path("run").join("consumer.log")).unwrap();
    assert!(consumer.contains("SUMMARY {"), "{consumer}");
}

#[test]
fn a_crashed_process_is_detected_held_cleaned_and_restarted() {
    let cell = Cell::new("crash", LIMIT);
    let probe = Node::open(&cell.prefix, "probe", 90).unwrap();
    let order_in: Input<SafetyOrder> = Input::new(&probe, service::SUPERVISOR_ORDER, None).unwrap();
    let g = fixture_graph(&cell, "tactile", "crash", "");
    let mut sup = cell.supervisor(&g, "run", &[]);
    let first = cell.pid_of("run", "sensor");
    let died = cell.wait_event("run", "died", Some("sensor"), Duration::from_secs(20));
    assert!(
        died["detail"].as_str().unwrap().contains("signal 6"),
        "{died}"
    );
    assert!(
        died["reaction"]
            .as_str()
            .unwrap()
            .starts_with("HOLD + freeze arm")
    );
    let rec = cell.wait_event("run", "recovered", Some("sensor"), Duration::from_secs(20));
    assert_eq!(rec["fault"], died["id"]);
    assert!(rec["restart_ms"].as_f64().unwrap() > 0.0);
    // The dead node's resources went before the new instance started.
    let events = cell.events("run");
    let pos = |pred: &dyn Fn(&serde_json::Value) -> bool| events.iter().position(pred).unwrap();
    let cleaned = pos(&|e| e["what"] == "stale_resources");
    let restarted = pos(&|e| {
        e["what"] == "started" && e["process"] == "sensor" && e["detail"] != format!("pid {first}")
    });
    assert!(cleaned < restarted, "{events:#?}");
    // HOLD and FreezeArm reached a listener, then Resume.
    let until = Instant::now() + Duration::from_secs(10);
    let mut got = Vec::new();
    while !got.contains(&SafetyOrderKind::Resume) && Instant::now() < until {
        got.extend(orders(&order_in));
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(
        &got[..2],
        [SafetyOrderKind::Hold, SafetyOrderKind::FreezeArm]
    );
    assert_eq!(got.last(), Some(&SafetyOrderKind::Resume));
    signal(sup.id(), libc::SIGTERM);
    assert!(wait_for(&mut sup, Duration::from_secs(20)).is_some());
    let s = cell.summary("run");
    assert_eq!(s["restarts"], 1);
    assert_eq!(s["safe_state"], false);
}

#[test]
fn a_hung_process_is_killed_and_restarted() {
    let cell = Cell::new("hang", LIMIT);
    let g = fixture_graph(&cell, "slip", "hang", "hang_ms = 600");
    let mut sup = cell.supervisor(&g, "run", &[]);
    let first = cell.pid_of("run", "sensor");
    let stalled = cell.wait_event("run", "stalled", Some("sensor"), Duration::from_secs(20));
    let hung = cell.wait_event("run", "hung", Some("sensor"), Duration::from_secs(20));
    assert!(
        hung["detail"]
            .as_str()
            .unwrap()
            .contains(&format!("pid {first}")),
        "{hung}"
    );
    assert!(
        hung["reaction"]
            .as_str()
            .unwrap()
            .contains("SIGKILL, then restart")
    );
    assert!(hung["id"].as_u64() > stalled["id"].as_u64());
    let rec = cell.wait_event("run", "recovered", Some("sensor"), Duration::from_secs(20));
    assert!(rec["restart_ms"].as_f64().unwrap() > 0.0, "{rec}");
    assert!(!alive(first), "the hung instance was killed");
    signal(sup.id(), libc::SIGTERM);
    assert!(wait_for(&mut sup, Duration::from_secs(20)).is_some());
    assert_eq!(cell.summary("run")["restarts"], 1);
}

#[test]
fn a_process_stopped_for_500_ms_stalls_and_its_late_outputs_are_rejected() {
    let cell = Cell::new("sigstop", LIMIT);
    // The consumer takes pings of any age and echoes them with their origin; the producer
    // refuses echoes older than 50 ms.
    let g = cell.graph("smoke.toml", &smoke(300, "", "50 ms", ""));
    let mut sup = cell.supervisor(&g, "run", &[]);
    let consumer = cell.pid_of("run", "consumer");
    std::thread::sleep(Duration::from_millis(800));
    signal(consumer, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    signal(consumer, libc::SIGCONT);
    cell.wait_event("run", "stalled", Some("consumer"), Duration::from_secs(10));
    let rej = cell.wait_event(
        "run",
        "rejected_inputs",
        Some("producer"),
        Duration::from_secs(10),
    );
    assert!(rej["detail"].as_str().unwrap().contains("Stale"), "{rej}");
    let status = wait_for(&mut sup, Duration::from_secs(30)).expect("supervisor ended");
    assert!(status.success());
    assert!(
        cell.events_of("run", "hung", None).is_empty(),
        "500 ms is a stall, not a hang"
    );
    let s = cell.summary("run");
    assert_eq!(s["restarts"], 0);
    assert!(
        s["processes"][0]["rejected_inputs"][0].as_u64().unwrap() > 0,
        "{s}"
    );
}

#[test]
fn nan_out_of_range_stale_repeated_future_and_jumping_samples_are_rejected_and_logged() {
    let cell = Cell::new("bad", LIMIT);
    let mut extra = String::new();
    for f in ["nan", "range", "stale", "repeat", "future", "jump"] {
        extra += &format!(
            "\n[[process]]\nname = \"{f}\"\nkind = \"smoke-producer\"\nperiod = \"10 ms\"\noutputs = [\"smoke/ping\"]\n[process.params]\nbinary = \"deftgrip-fixture\"\nfault = \"{f}\"\nafter = 5\ncount = 60\n"
        );
    }
    let g = cell.graph(
        "bad.toml",
        &format!(
            r#"
[graph]
name = "bad"
prefix = "unused"

[[process]]
name = "consumer"
kind = "smoke-consumer"
trigger = "smoke/ping"
deadline = "100 ms"
[[process.input]]
service = "smoke/ping"
max_age = "50 ms"
[process.params]
count = 1000000
idle_ms = 1500
{extra}"#
        ),
    );
    let mut sup = cell.supervisor(&g, "run", &[]);
    let status = wait_for(&mut sup, Duration::from_secs(40)).expect("supervisor ended");
    assert!(status.success(), "{}", cell.stderr("run"));
    let consumer: String = cell
        .events_of("run", "rejected_inputs", Some("consumer"))
        .iter()
        .map(|e| e["detail"].as_str().unwrap().to_string())
        .collect();
    for reason in ["NonFinite", "Stale", "Repeat", "Future", "Jump"] {
        assert!(
            consumer.contains(reason),
            "consumer did not reject {reason}: {consumer}"
        );
    }
    let s = cell.summary("run");
    let ping = &s["topics"][0];
    assert_eq!(ping["name"], "smoke/ping");
    // The supervisor's own read: NaN (2), repeats (1), out-of-range (4), stamps from the
    // future (6) and sequence jumps (7) refused; stale samples are only stale for consumers
    // with a max age; nothing is foreign, every fixture is the supervisor's child (8).
    assert_eq!(ping["rejected"][8], 0, "{ping}");
    for code in [1, 2, 4, 6, 7] {
        assert!(ping["rejected"][code].as_u64().unwrap() > 0, "{ping}");
    }
    assert_eq!(ping["rejected"][0], 0);
}

/// A kill can leave a service half-created; the clean start's opens wait it out (iceoryx2's
/// 1 s creation timeout), remove it and open again (`runtime::port::open_retrying`), so the
/// clean start needs no manual clean-up and no process of it fails.
#[test]
fn sigkill_during_startup_50_times_then_a_clean_start() {
    let cell = Cell::new("startup", Duration::from_secs(100));
    let g = cell.graph("smoke.toml", &smoke(30, "max_age = \"20 ms\"", "50 ms", ""));
    let mut seed = 12345u64;
    for i in 0..50 {
        let mut sup = cell.supervisor(&g, &format!("kill{i}"), &[]);
        // A kill somewhere in the first 150 ms: before, during and after the children open
        // their nodes and services.
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        std::thread::sleep(Duration::from_millis((seed >> 33) % 150));
        let _ = sup.kill();
        let _ = sup.wait();
        kill_prefix(&cell.prefix);
    }
    let mut sup = cell.supervisor(&g, "clean", &[]);
    let status = wait_for(&mut sup, Duration::from_secs(30)).unwrap_or_else(|| {
        // Where it hangs: its threads' stacks (when gdb is there), its events, its children.
        let stacks = Command::new("gdb")
            .args(["-batch", "-p", &sup.id().to_string(), "-ex", "thread apply all bt 30"])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).to_string())
            .unwrap_or_else(|e| format!("(no gdb: {e})"));
        let events = std::fs::read_to_string(cell.path("clean").join("events.jsonl"))
            .unwrap_or_default();
        let children: Vec<String> = pids_with_prefix(&cell.prefix)
            .iter()
            .map(|p| {
                std::fs::read_to_string(format!("/proc/{p}/cmdline"))
                    .unwrap_or_default()
                    .replace('\0', " ")
            })
            .collect();
        let _ = sup.kill();
        panic!(
            "the clean start did not end within 30 s\nstderr: {}\nevents: {events}\nprocesses: {children:?}\nstacks:\n{stacks}",
            cell.stderr("clean")
        )
    });
    assert!(status.success(), "{}", cell.stderr("clean"));
    let s = cell.summary("clean");
    assert!(s["chains"][0]["count"].as_u64().unwrap() >= 25, "{s}");
    assert_eq!(s["restarts"], 0);
}

#[test]
fn a_rogue_second_publisher_is_refused_and_a_squatter_stops_the_supervisor() {
    let cell = Cell::new("rogue", LIMIT);
    let rogue = env!("CARGO_BIN_EXE_deftgrip-fixture-rogue");
    let g = cell.graph(
        "smoke.toml",
        &smoke(150, "max_age = \"20 ms\"", "50 ms", ""),
    );
    let mut sup = cell.supervisor(&g, "run", &[]);
    cell.pid_of("run", "producer");
    let out = Command::new(rogue)
        .args([
            "--prefix",
            &cell.prefix,
            "--mode",
            "second",
            "--linger-ms",
            "700",
        ])
        .env("DEFTGRIP_PREFIX", &cell.prefix)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.starts_with("REFUSED"),
        "{text}"
    );
    let foreign = cell.wait_event(
        "run",
        "foreign_node",
        Some("rogue"),
        Duration::from_secs(10),
    );
    assert_eq!(foreign["kind"], "security");
    assert!(
        wait_for(&mut sup, Duration::from_secs(30))
            .unwrap()
            .success()
    );

    // Under another prefix, a rogue creates the order service first admitting 4 publishers.
    let squat = Cell::new("squat", LIMIT);
    let mut squatter = Command::new(rogue)
        .args([
            "--prefix",
            &squat.prefix,
            "--mode",
            "squat",
            "--hold-s",
            "20",
        ])
        .env("DEFTGRIP_PREFIX", &squat.prefix)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(squatter.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    assert_eq!(line.trim(), "SQUATTING");
    let g = squat.graph("smoke.toml", &smoke(50, "", "50 ms", ""));
    let mut sup = squat.supervisor(&g, "run", &[]);
    assert_eq!(
        wait_for(&mut sup, Duration::from_secs(20)).unwrap().code(),
        Some(3)
    );
    assert!(
        squat.stderr("run").contains("admits 4 publishers"),
        "{}",
        squat.stderr("run")
    );
    let _ = squatter.kill();
    let _ = squatter.wait();
}

#[test]
fn a_chain_over_budget_is_published_logged_and_holds() {
    let cell = Cell::new("budget", LIMIT);
    let probe = Node::open(&cell.prefix, "probe", 90).unwrap();
    let viol: Input<BudgetViolation> = Input::new(&probe, service::VIOLATION, None).unwrap();
    let orders_in: Input<SafetyOrder> =
        Input::new(&probe, service::SUPERVISOR_ORDER, None).unwrap();
    // No echo crosses a process boundary in under a microsecond.
    let g = cell.graph("smoke.toml", &smoke(60, "max_age = \"20 ms\"", "1 us", ""));
    let mut sup = cell.supervisor(&g, "run", &[]);
    let e = cell.wait_event("run", "chain_budget", None, Duration::from_secs(20));
    assert!(
        e["detail"].as_str().unwrap().contains("> budget 0.001 ms"),
        "{e}"
    );
    assert!(e["reaction"].as_str().unwrap().starts_with("HOLD"));
    let mut chain = 0;
    let mut held = false;
    let until = Instant::now() + Duration::from_secs(30);
    while sup.try_wait().unwrap().is_none() && Instant::now() < until {
        while let Ok(Some(v)) = viol.receive(runtime::monotonic_ns()) {
            if v.kind == ViolationKind::Chain.code() {
                assert!(v.latency_ns > v.budget_ns && v.budget_ns == 1_000);
                chain += 1;
            }
        }
        held |= orders(&orders_in).contains(&SafetyOrderKind::Hold);
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        wait_for(&mut sup, Duration::from_secs(5))
            .unwrap()
            .success()
    );
    assert!(chain > 0, "no chain violation was published");
    assert!(held, "no HOLD was ordered");
    let s = cell.summary("run");
    assert!(
        s["chains"][0]["misses"].as_u64().unwrap() >= 50,
        "{}",
        s["chains"][0]
    );
}
