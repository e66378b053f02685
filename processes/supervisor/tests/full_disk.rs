//! A full disk under the run: the supervisor's event log and summary on `/dev/full` (every
//! write fails with ENOSPC), and a recorder whose files stop growing. Supervision goes on, the
//! run is not lost, the recording stops and says so, and the control path never notices.
//! Time bounds only stop hung tests.

mod cell;
mod common;

use std::os::unix::fs::{DirBuilderExt, PermissionsExt};
use std::path::Path;
use std::time::Duration;

use cell::Pick;
use common::{Cell, smoke, wait_for};
use runtime::{Input, monotonic_ns};
use shm_types::{Heartbeat, ProcessState, service};

const LIMIT: Duration = Duration::from_secs(150);

/// The `EVENT` lines the supervisor printed in run `run`.
fn printed_events(cell: &Cell, run: &str) -> Vec<serde_json::Value> {
    std::fs::read_to_string(cell.path(&format!("{run}.out")))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.strip_prefix("EVENT "))
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

/// The number before `word` in `text` ("12 dropped" → 12).
fn count_before(text: &str, word: &str) -> u64 {
    let at = text
        .find(&format!(" {word}"))
        .unwrap_or_else(|| panic!("no \"{word}\" in {text}"));
    text[..at]
        .rsplit(|c: char| !c.is_ascii_digit())
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count before \"{word}\" in {text}"))
}

#[test]
fn a_supervisor_whose_event_log_is_on_a_full_disk_still_restarts_a_crashed_process() {
    let cell = Cell::new("fulllog", LIMIT);
    let marker = cell.path("marker");
    // A sensor that aborts after 30 samples, once; the consumer of the smoke graph reads it.
    let g = cell.graph(
        "g.toml",
        &format!(
            r#"
[graph]
name = "fulllog"
prefix = "unused"

[[process]]
name = "sensor"
kind = "tactile"
period = "10 ms"
outputs = ["smoke/ping"]
[process.params]
binary = "deftgrip-fixture"
fault = "crash"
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
    );
    let run = cell.path("run");
    std::fs::DirBuilder::new().mode(0o700).create(&run).unwrap();
    for name in ["events.jsonl", "summary.md"] {
        std::os::unix::fs::symlink("/dev/full", run.join(name)).unwrap();
    }
    // What the supervisor says of its log on `graph/health`, read while it runs.
    let probe = runtime::Node::open(&cell.prefix, "probe", 90).unwrap();
    let healths: Input<shm_types::Health> = Input::new(&probe, service::HEALTH, None).unwrap();
    let mut sup = cell.supervisor(&g, "run", &["--duration-s", "6", "--quiet-summary"]);
    let until = std::time::Instant::now() + Duration::from_secs(60);
    let mut reported_dropped = 0u32;
    let status = loop {
        while let Ok(Some(h)) = healths.receive(monotonic_ns()) {
            reported_dropped = reported_dropped.max(h.log_dropped);
        }
        if let Some(status) = sup.try_wait().unwrap() {
            break status;
        }
        assert!(
            std::time::Instant::now() < until,
            "the supervisor did not end"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let stderr = cell.stderr("run");
    assert!(status.success(), "{status:?}: {stderr}");

    // Supervision went on with the log failing: the crash was seen, and the sensor restarted.
    let events = printed_events(&cell, "run");
    let of = |what: &str| {
        events
            .iter()
            .filter(|e| e["what"] == what && e["process"] == "sensor")
            .count()
    };
    assert_eq!(of("died"), 1, "{events:#?}");
    assert_eq!(of("recovered"), 1, "{events:#?}");
    let s = cell.summary("run");
    assert_eq!(s["restarts"], 1, "{s}");
    assert!(
        s["stop_reason"].as_str().unwrap().contains("duration"),
        "{s}"
    );

    // The log's fault: every line dropped and counted, none written, the link left as it was.
    let fault = s["faults"]
        .as_array()
        .unwrap()
        .iter()
        .find(|f| f["what"] == "events_log")
        .unwrap_or_else(|| panic!("no events_log fault in the summary: {s}"));
    let detail = fault["detail"].as_str().unwrap();
    assert!(detail.contains("No space left on device"), "{detail}");
    assert_eq!(count_before(detail, "lines written"), 0, "{detail}");
    assert_eq!(
        count_before(detail, "dropped"),
        events.len() as u64,
        "every printed event was a dropped line: {detail}"
    );
    assert!(count_before(detail, "failed writes") >= 1, "{detail}");
    // And on `graph/health`, while it ran: lines dropped, never more than in the end.
    assert!(
        reported_dropped > 0 && u64::from(reported_dropped) <= count_before(detail, "dropped"),
        "the supervisor's health reported {reported_dropped} dropped lines: {detail}"
    );
    assert_eq!(
        std::fs::read_link(run.join("events.jsonl")).unwrap(),
        Path::new("/dev/full")
    );
    assert!(
        printed_events(&cell, "run")
            .iter()
            .any(|e| e["what"] == "events_log" && e["kind"] == "fault"),
        "the log's fault was not printed"
    );

    // The summary that could not be written: said, printed anyway, and the run's own status.
    assert!(
        stderr.contains("summary.md cannot be written: No space left on device"),
        "{stderr}"
    );
    let out = std::fs::read_to_string(cell.path("run.out")).unwrap();
    assert!(
        out.contains("# Supervisor summary: graph \"fulllog\""),
        "the summary's markdown was not printed despite the failed file: {out}"
    );
    assert!(out.lines().any(|l| l.starts_with("SUMMARY {")), "{out}");
}

/// A bin folder with every process binary of `real` and, as `deftgrip-recorder`, a script
/// that runs the real recorder with a file-size limit of 2 MiB and SIGXFSZ ignored: every
/// write that would grow one of its files past the limit fails (EFBIG), as on a full disk,
/// without a mount and for any user.
fn bins_with_a_full_disk_for_the_recorder(cell: &Cell, real: &Path) -> std::path::PathBuf {
    let bins = cell.path("bin");
    std::fs::create_dir(&bins).unwrap();
    for e in std::fs::read_dir(real).unwrap().flatten() {
        let path = e.path();
        if cell::is_binary(&path) && e.file_name() != "deftgrip-recorder" {
            std::os::unix::fs::symlink(&path, bins.join(e.file_name())).unwrap();
        }
    }
    let script = bins.join("deftgrip-recorder");
    std::fs::write(
        &script,
        format!(
            "#!/bin/sh\ntrap '' XFSZ\nulimit -f 4096\nexec {} \"$@\"\n",
            real.join("deftgrip-recorder").display()
        ),
    )
    .unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o700)).unwrap();
    bins
}

#[test]
fn a_recorder_on_a_full_disk_stops_recording_says_so_and_the_pick_goes_on() {
    let cell = Cell::new("fullrec", LIMIT);
    let bins = bins_with_a_full_disk_for_the_recorder(&cell, &common::bin_dir());
    // Raw frames (0.9 MB each) fill the 2 MiB within the first second of the pick.
    let text = cell::graph(
        r#"
[[process]]
name = "recorder"
kind = "recorder"
[[process.input]]
service = "camera/frame"
[[process.input]]
service = "tactile/sample"
[[process.input]]
service = "world/truth"
[process.params]
frames = "raw"
flush_ms = 50
"#,
    );
    let bins_arg = bins.display().to_string();
    let mut p = Pick::start(cell, &text, &["--bin-dir", &bins_arg, "--quiet-summary"]);
    let heartbeats: Input<Heartbeat> =
        Input::new(p.probe.as_ref().unwrap(), service::HEARTBEAT, None).unwrap();
    let recorder_id = text
        .split("[[process]]")
        .skip(1)
        .position(|entry| entry.contains("name = \"recorder\""))
        .unwrap() as u32;
    let mut faulted_beats = 0;
    let until = std::time::Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = p.until_exit(Duration::from_millis(100)) {
            break s;
        }
        while let Ok(Some(hb)) = heartbeats.receive(monotonic_ns()) {
            if hb.stamp.source == recorder_id && hb.state == ProcessState::Faulted.code() {
                faulted_beats += 1;
            }
        }
        assert!(
            std::time::Instant::now() < until,
            "the pick did not end; phases {:?}",
            p.phases
        );
    };
    let events = p.events();
    assert!(status.success(), "{status:?}: {}", p.cell.stderr("run"));

    // The pick went on to its end, judged by the world's truth.
    assert!(
        p.phases.contains(&shm_types::Phase::Release),
        "{:?}",
        p.phases
    );
    assert!(!p.dropped(), "dropped: {:?}", p.last_truth);
    assert!(!p.crushed(), "crushed or damaged: {:?}", p.last_truth);
    let s = p.cell.summary("run");
    assert_eq!(s["stop_reason"], "the job is done", "{s}");

    // The recorder said so, in its log and its heartbeat, and was neither restarted nor the
    // cause of a safe state.
    let log = std::fs::read_to_string(p.cell.path("run").join("recorder.log")).unwrap();
    assert!(log.contains("recording stopped:"), "{log}");
    assert!(
        log.contains("recording stopped: ") && log.contains(": File too large"),
        "{log}"
    );
    assert!(faulted_beats > 0, "no Faulted heartbeat from the recorder");
    let device = events
        .iter()
        .find(|e| e["what"] == "device" && e["process"] == "recorder")
        .unwrap_or_else(|| panic!("the supervisor saw no recorder fault: {events:#?}"));
    assert!(
        device["reaction"]
            .as_str()
            .unwrap()
            .starts_with("continue degraded without recorder"),
        "{device}"
    );
    for e in &events {
        if e["process"] == "recorder" {
            assert!(
                !e["reaction"].as_str().unwrap_or("").starts_with("HOLD"),
                "the recorder caused a safe state: {e}"
            );
        }
    }
    let recorder = s["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "recorder")
        .unwrap();
    assert_eq!(recorder["restarts"], 0, "{recorder}");
    // The file stopped where the limit is.
    let mcap = std::fs::read_dir(p.cell.path("run"))
        .unwrap()
        .flatten()
        .find(|e| e.file_name().to_string_lossy().ends_with(".mcap"))
        .expect("no recording file");
    assert!(mcap.metadata().unwrap().len() <= 4096 * 512);
    let orders = s["orders"].as_u64().unwrap();
    eprintln!(
        "recorder: {faulted_beats} Faulted heartbeats; safe-state orders in the run: {orders}"
    );
}

#[test]
fn the_smoke_graph_with_its_log_on_a_full_disk_runs_to_its_end() {
    // The plainest run: nothing goes wrong but the log; the job ends and the summary is there.
    let cell = Cell::new("fullsmoke", LIMIT);
    let g = cell.graph(
        "smoke.toml",
        &smoke(100, "max_age = \"20 ms\"", "50 ms", ""),
    );
    let run = cell.path("run");
    std::fs::DirBuilder::new().mode(0o700).create(&run).unwrap();
    std::os::unix::fs::symlink("/dev/full", run.join("events.jsonl")).unwrap();
    let mut sup = cell.supervisor(&g, "run", &["--quiet-summary"]);
    let status = wait_for(&mut sup, Duration::from_secs(60)).expect("the supervisor ended");
    assert!(status.success(), "{}", cell.stderr("run"));
    let s = cell.summary("run");
    assert_eq!(s["stop_reason"], "the job is done");
    assert!(s["chains"][0]["count"].as_u64().unwrap() >= 25, "{s}");
}
