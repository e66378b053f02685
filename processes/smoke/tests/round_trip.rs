//! Two real process binaries round-trip stamped samples over iceoryx2, and two such graphs run
//! at the same time under different isolation prefixes without seeing each other.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use smoke::Summary;

const GRAPH: &str = r#"
[graph]
name = "round-trip"
prefix = "unused"

[[process]]
name = "producer"
kind = "smoke-producer"
period = "2 ms"
outputs = ["smoke/ping"]
[[process.input]]
service = "smoke/pong"
[process.params]
count = COUNT
token = TOKEN
linger_ms = 2000

[[process]]
name = "consumer"
kind = "smoke-consumer"
trigger = "smoke/ping"
deadline = "200 ms"
outputs = ["smoke/pong"]
[[process.input]]
service = "smoke/ping"
[process.params]
count = COUNT
echo = true
token = TOKEN
"#;

/// Kills the children when the test ends or panics, and bounds the time a hung test may take.
struct Graph {
    children: Vec<std::process::Child>,
}

impl Drop for Graph {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn run_graph(prefix: &str, token: u32, count: u64) -> (Summary, Summary) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("graph.toml");
    let text = GRAPH
        .replace("COUNT", &count.to_string())
        .replace("TOKEN", &token.to_string());
    std::fs::write(&path, text).unwrap();
    let spawn = |exe: &str, name: &str| {
        Command::new(exe)
            .args(["--graph", path.to_str().unwrap(), "--process", name])
            .env("DEFTGRIP_PREFIX", prefix)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap()
    };
    let mut graph = Graph {
        children: Vec::new(),
    };
    graph.children.push(spawn(
        env!("CARGO_BIN_EXE_deftgrip-smoke-consumer"),
        "consumer",
    ));
    graph.children.push(spawn(
        env!("CARGO_BIN_EXE_deftgrip-smoke-producer"),
        "producer",
    ));
    let (tx, rx) = std::sync::mpsc::channel();
    for child in &mut graph.children {
        let out = child.stdout.take().unwrap();
        let tx = tx.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if let Some(s) = Summary::parse(&line) {
                    let _ = tx.send(s);
                }
            }
        });
    }
    let until = Instant::now() + Duration::from_secs(60);
    let mut summaries = Vec::new();
    while summaries.len() < 2 {
        let left = until.saturating_duration_since(Instant::now());
        assert!(!left.is_zero(), "graph {prefix} did not finish within 60 s");
        if let Ok(s) = rx.recv_timeout(left) {
            summaries.push(s);
        }
    }
    for c in &mut graph.children {
        assert!(c.wait().unwrap().success());
    }
    let producer = summaries
        .iter()
        .find(|s| s.process == "producer")
        .unwrap()
        .clone();
    let consumer = summaries
        .iter()
        .find(|s| s.process == "consumer")
        .unwrap()
        .clone();
    (producer, consumer)
}

fn assert_own_round_trip(prefix: &str, token: u32) {
    let count = 400;
    let (producer, consumer) = run_graph(prefix, token, count);
    assert_eq!(producer.sent, count);
    assert_eq!(
        consumer.foreign, 0,
        "{prefix}: samples of another graph arrived"
    );
    assert_eq!(
        consumer.sources,
        vec![0],
        "{prefix}: only the producer (node 0) publishes"
    );
    // Every sample arrived and was echoed; none was rejected or lost.
    assert_eq!(consumer.received, count, "{consumer:?}");
    assert_eq!((consumer.rejected, consumer.gaps), (0, 0), "{consumer:?}");
    assert_eq!(
        producer.received, count,
        "every echo came back: {producer:?}"
    );
    // Latency from the stamps is measured, and a round trip takes longer than one way.
    assert!(
        consumer.p50_us > 0 && producer.p50_us >= consumer.p50_us,
        "{producer:?} {consumer:?}"
    );
}

#[test]
fn two_processes_round_trip_stamped_samples() {
    let prefix = format!("rt_a_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    assert_own_round_trip(&prefix, 11);
}

#[test]
fn a_second_graph_with_another_prefix_runs_alongside_without_crosstalk() {
    let prefix = format!("rt_b_{}", std::process::id());
    let _files = runtime::node::GraphFilesGuard(prefix.clone());
    assert_own_round_trip(&prefix, 22);
}
