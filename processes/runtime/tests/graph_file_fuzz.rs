//! The graph file as untrusted input: seeded property tests of the parser and its checks
//! (arbitrary bytes, files of random graph lines, mutations of every graph file of the repository),
//! each input either accepted or refused with a located error and never a panic, and the
//! crafted files of issue 16 as regression tests.

use std::cell::Cell;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
use runtime::contract::names;
use runtime::graph::{ConfigError, Graph, LIMITS};

const CASES: u32 = 10_000;

fn runner(seed: &[u8; 32]) -> TestRunner {
    let config = Config {
        cases: CASES,
        failure_persistence: None,
        ..Config::default()
    };
    TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, seed))
}

fn parse(src: &str) -> Result<Graph, ConfigError> {
    Graph::parse(Path::new("fuzz.toml"), src, None, 4)
}

/// Every graph file of the repository: the shipped graphs, the benchmarks', the tests'.
fn graph_files() -> Vec<(PathBuf, String)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let mut files = Vec::new();
    for dir in [
        "launch/graphs",
        "launch/tests/graphs",
        "perf/graphs",
        "processes/supervisor/tests/graphs",
    ] {
        for entry in std::fs::read_dir(root.join(dir)).unwrap() {
            let path = entry.unwrap().path();
            let name = path.to_string_lossy().to_string();
            if name.ends_with(".toml") && !name.ends_with(".delays.toml") {
                let text = std::fs::read_to_string(&path).unwrap();
                files.push((path, text));
            }
        }
    }
    files.sort();
    files
}

/// A refusal says what and where: a message, and a line or a key.
fn assert_located(e: &ConfigError) {
    assert!(!e.message.is_empty(), "{e}");
    assert!(
        e.line > 0 || !e.key.is_empty() || e.message.contains("bytes"),
        "{e}"
    );
}

#[test]
fn ten_thousand_arbitrary_byte_strings_are_refused_without_a_panic() {
    let cases = Cell::new(0u32);
    runner(b"graph file: arbitrary bytes 0001")
        .run(&proptest::collection::vec(any::<u8>(), 0..2048), |bytes| {
            cases.set(cases.get() + 1);
            let text = String::from_utf8_lossy(&bytes);
            // Random bytes are no graph: no [graph] table with a name and a prefix.
            let e = parse(&text).expect_err("random bytes are not a graph");
            assert_located(&e);
            Ok(())
        })
        .unwrap();
    eprintln!("{} arbitrary byte strings refused", cases.get());
    assert!(cases.get() >= CASES);
}

/// Table headers of a graph file.
const HEADERS: &[&str] = &[
    "[graph]",
    "[[process]]",
    "[[process.input]]",
    "[process.params]",
    "[[chain]]",
];

/// Keys of a graph file.
const KEYS: &[&str] = &[
    "name",
    "prefix",
    "kind",
    "backend",
    "period",
    "trigger",
    "deadline",
    "outputs",
    "service",
    "max_age",
    "state_age",
    "feeds",
    "cpu",
    "priority",
    "from",
    "to",
    "budget",
    "on_miss",
    "count",
    "require_rt",
];

/// Values, good and bad, for those keys.
const VALUES: &[&str] = &[
    "\"slip\"",
    "\"p\"",
    "\"q\"",
    "\"smoke-producer\"",
    "\"smoke-consumer\"",
    "\"recorder\"",
    "\"smoke/ping\"",
    "\"smoke/pong\"",
    "\"grasp/grip_command\"",
    "\"10 ms\"",
    "\"50 ms\"",
    "\"0 ns\"",
    "\"../../x\"",
    "[\"smoke/ping\"]",
    "[\"smoke/pong\"]",
    "[\"grasp/grip_command\"]",
    "[]",
    "\"warn\"",
    "0",
    "1",
    "-1",
    "99999999999999999999",
    "1e308",
    "true",
    "{ a = 1 }",
    "[[1]]",
];

/// One line of a generated graph file.
fn line() -> impl Strategy<Value = String> {
    prop_oneof![
        1 => proptest::sample::select(HEADERS).prop_map(str::to_string),
        4 => (proptest::sample::select(KEYS), proptest::sample::select(VALUES))
            .prop_map(|(k, v)| format!("{k} = {v}")),
    ]
}

#[test]
fn ten_thousand_generated_graphs_are_accepted_or_refused_without_a_panic() {
    let (cases, accepted) = (Cell::new(0u32), Cell::new(0u32));
    // A valid [graph] table, then lines of headers and keys in any order.
    let files = proptest::collection::vec(line(), 0..60);
    runner(b"graph file: generated lines 0002")
        .run(&files, |lines| {
            cases.set(cases.get() + 1);
            let text = format!(
                "[graph]\nname = \"g\"\nprefix = \"g\"\n{}\n",
                lines.join("\n")
            );
            match parse(&text) {
                Ok(_) => accepted.set(accepted.get() + 1),
                Err(e) => assert_located(&e),
            }
            Ok(())
        })
        .unwrap();
    eprintln!(
        "{} generated graphs: {} accepted",
        cases.get(),
        accepted.get()
    );
    assert!(cases.get() >= CASES);
    assert!(accepted.get() > 0);
}

/// One mutation of a graph file's text.
#[derive(Debug, Clone)]
enum Mutation {
    /// Delete line `n` (modulo the line count).
    Delete(usize),
    /// Give the key on (or after) line `n` this value.
    Value(usize, String),
    /// Duplicate line `n`.
    Duplicate(usize),
    /// Cut the text at this byte.
    Cut(usize),
}

const EDGES: &[&str] = &[
    "0",
    "-1",
    "1e308",
    "-1e308",
    "nan",
    "inf",
    "18446744073709551615",
    "9223372036854775807",
    "-9223372036854775808",
    "\"0 ns\"",
    "\"0.4 ns\"",
    "\"1e9 s\"",
    "\"99999999999999999999 s\"",
    "\"\"",
    "\"../../x\"",
    "\"slip/../state\"",
    "\"a\\u0000b\"",
    "[]",
    "{}",
    "true",
    "[[[[[[[[1]]]]]]]]",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        any::<usize>().prop_map(Mutation::Delete),
        any::<usize>().prop_map(Mutation::Duplicate),
        (any::<usize>(), proptest::sample::select(EDGES))
            .prop_map(|(l, v)| Mutation::Value(l, v.to_string())),
        (any::<usize>(), any::<i64>()).prop_map(|(l, v)| Mutation::Value(l, v.to_string())),
        (any::<usize>(), any::<f64>()).prop_map(|(l, v)| Mutation::Value(l, format!("{v:?}"))),
        (any::<usize>(), 0usize..300_000)
            .prop_map(|(l, n)| Mutation::Value(l, format!("\"{}\"", "x".repeat(n)))),
        any::<usize>().prop_map(Mutation::Cut),
    ]
}

fn apply(src: &str, mutations: &[Mutation]) -> String {
    let mut lines: Vec<String> = src.lines().map(str::to_string).collect();
    for m in mutations {
        if lines.is_empty() {
            break;
        }
        let n = lines.len();
        match m {
            Mutation::Delete(l) => {
                lines.remove(l % n);
            }
            Mutation::Duplicate(l) => {
                let line = lines[l % n].clone();
                lines.insert(l % n, line);
            }
            Mutation::Value(l, v) => {
                if let Some(i) = (0..n)
                    .map(|k| (l % n + k) % n)
                    .find(|&i| lines[i].contains(" = "))
                {
                    let key = lines[i].split(" = ").next().unwrap_or("").to_string();
                    lines[i] = format!("{key} = {v}");
                }
            }
            Mutation::Cut(at) => {
                let joined = lines.join("\n");
                let mut cut = at % (joined.len() + 1);
                while !joined.is_char_boundary(cut) {
                    cut -= 1;
                }
                lines = joined[..cut].lines().map(str::to_string).collect();
            }
        }
    }
    lines.join("\n")
}

#[test]
fn ten_thousand_mutations_of_the_repository_graphs_are_accepted_or_refused_without_a_panic() {
    let files = graph_files();
    assert!(files.len() >= 20, "{} graph files", files.len());
    let (cases, accepted) = (Cell::new(0u32), Cell::new(0u32));
    let strategy = (0..files.len(), proptest::collection::vec(mutation(), 1..4));
    runner(b"graph file: mutated repo graphs3")
        .run(&strategy, |(which, mutations)| {
            cases.set(cases.get() + 1);
            let text = apply(&files[which].1, &mutations);
            match parse(&text) {
                Ok(g) => {
                    accepted.set(accepted.get() + 1);
                    // What is accepted keeps the bounds and the rules of names.
                    assert!(g.processes.len() <= LIMITS.processes);
                    for p in &g.processes {
                        assert!(names::valid_name(&p.name), "{}", p.name);
                        assert!(p.inputs.iter().all(|i| i.max_age != Some(Duration::ZERO)));
                    }
                }
                Err(e) => assert_located(&e),
            }
            Ok(())
        })
        .unwrap();
    eprintln!(
        "{} mutated graphs: {} accepted",
        cases.get(),
        accepted.get()
    );
    assert!(cases.get() >= CASES);
    assert!(accepted.get() > 0);
}

/// A graph of `n` smallest valid entries.
fn many(n: usize) -> String {
    let mut src = String::from("[graph]\nname = \"many\"\nprefix = \"many\"\n");
    for i in 0..n {
        src += &format!("[[process]]\nname = \"p{i}\"\nkind = \"recorder\"\n");
    }
    src
}

#[test]
fn a_file_of_450_000_processes_is_refused_at_once() {
    // 450 000 processes kept `deftgrip check` busy for more than a minute.
    let text = many(450_000);
    let mut file = tempfile::NamedTempFile::new().unwrap();
    file.write_all(text.as_bytes()).unwrap();
    let start = Instant::now();
    let e = Graph::load(file.path()).unwrap_err();
    let took = start.elapsed();
    eprintln!(
        "450 000 processes ({} bytes) refused in {took:?}",
        text.len()
    );
    assert_eq!(
        e.message,
        format!(
            "the file has {} bytes, above the 1048576 bytes a graph file may have (docs/graph-file.md, \"Limits\"; a real cell's graph has about 15 kB)",
            text.len()
        )
    );
    // Through a pipe, whose size is unknown, no more than the bound plus one byte is read.
    let mut child = std::process::Command::new("cat")
        .arg(file.path())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pipe = format!("/proc/self/fd/{}", {
        use std::os::fd::AsRawFd;
        child.stdout.as_ref().unwrap().as_raw_fd()
    });
    let e = Graph::load(Path::new(&pipe)).unwrap_err();
    assert!(
        e.message
            .starts_with("the file has more than 1048576 bytes"),
        "{e}"
    );
    drop(child.stdout.take());
    let _ = child.kill();
    child.wait().unwrap();
    assert!(took < Duration::from_secs(1), "{took:?}");
}

#[test]
fn a_file_within_the_size_bound_but_with_too_many_processes_is_refused_by_count() {
    let mut file = tempfile::NamedTempFile::new().unwrap();
    file.write_all(many(5_000).as_bytes()).unwrap();
    let e = Graph::load(file.path()).unwrap_err();
    assert_eq!(e.key, "process");
    assert!(
        e.message.starts_with("5000 processes, above the 256"),
        "{e}"
    );
}

#[test]
fn a_file_that_is_not_utf8_is_refused_with_its_line() {
    let mut file = tempfile::NamedTempFile::new().unwrap();
    file.write_all(b"[graph]\nname = \"a\xffb\"\n").unwrap();
    let e = Graph::load(file.path()).unwrap_err();
    assert_eq!((e.line, e.column), (2, 10), "{e}");
    assert!(e.message.contains("not UTF-8"), "{e}");
}

#[test]
fn the_crafted_graphs_of_the_issue_are_refused() {
    let smoke = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch/graphs/smoke.toml"),
    )
    .unwrap();
    parse(&smoke).unwrap();
    let first_name = smoke
        .lines()
        .filter(|l| l.starts_with("name = "))
        .nth(1)
        .unwrap()
        .to_string();
    let e = parse(&smoke.replacen(&first_name, "name = \"../../x\"", 1)).unwrap_err();
    assert_eq!(e.key, "process[0].name", "{e}");
    assert!(e.message.contains("\"../../x\" is not accepted"), "{e}");

    let max_age = smoke
        .lines()
        .find(|l| l.starts_with("max_age = "))
        .unwrap()
        .to_string();
    let e = parse(&smoke.replacen(&max_age, "max_age = \"0 ns\"", 1)).unwrap_err();
    assert!(e.key.ends_with(".max_age"), "{e}");
    assert!(e.message.contains("is zero"), "{e}");
}
