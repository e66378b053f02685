//! A recording made by `deftgrip run` (the shipped simulated-cell graph, recorder included,
//! with one object) read back, and replayed: channels, schemas and message counts against the
//! supervisor's summary (every frame kept, as JPEG; violations as counts), and the slip
//! regulator's output reproduced bit for bit by `deftgrip replay` from it, vision replayed
//! from the decoded frames. Both tests share one run of at most 25 s.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use recording::read;

fn bin(name: &str) -> PathBuf {
    let path = runtime::spawn::bin_dir().join(name);
    assert!(
        path.is_file(),
        "{} not found: build the binaries first (cargo build --release --workspace --bins) and set DEFTGRIP_BIN_DIR",
        path.display()
    );
    path
}

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .unwrap()
        .to_path_buf()
}

struct Run {
    _dir: tempfile::TempDir,
    run_dir: PathBuf,
    files: Vec<PathBuf>,
    summary: serde_json::Value,
    recorder_inputs: Vec<String>,
}

/// One pick of a boiled egg on the shipped sim-cell graph, recorded.
fn run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let text =
            std::fs::read_to_string(repo_root().join("launch/graphs/sim-cell.toml")).unwrap();
        let mut graph: toml::Table = toml::from_str(&text).unwrap();
        let mut recorder_inputs = Vec::new();
        for p in graph["process"].as_array_mut().unwrap() {
            let p = p.as_table_mut().unwrap();
            let kind = p["kind"].as_str().unwrap().to_string();
            if kind == "recorder" {
                for i in p["input"].as_array().unwrap() {
                    recorder_inputs.push(i["service"].as_str().unwrap().to_string());
                }
            }
            let params = p.get_mut("params").and_then(|v| v.as_table_mut());
            match (kind.as_str(), params) {
                ("world", Some(params)) => {
                    params.insert(
                        "objects".into(),
                        toml::Value::Array(vec!["boiled_egg_a".into()]),
                    );
                }
                ("grasp", Some(params)) => {
                    params.insert("picks".into(), toml::Value::Integer(1));
                }
                _ => {}
            }
        }
        assert!(
            recorder_inputs.len() >= 10,
            "the shipped graph records {recorder_inputs:?}"
        );
        let path = dir.path().join("one-egg.toml");
        std::fs::write(&path, toml::to_string(&graph).unwrap()).unwrap();
        let run_dir = dir.path().join("run");
        let out = Command::new(bin("deftgrip"))
            .current_dir(repo_root())
            .arg("run")
            .arg("--graph")
            .arg(&path)
            .args(["--timeout-s", "25", "--run-dir"])
            .arg(&run_dir)
            .env("DEFTGRIP_PREFIX", format!("rec_run_{}", std::process::id()))
            .output()
            .unwrap();
        runtime::node::remove_graph_files(&format!("rec_run_{}", std::process::id()));
        // The pick's outcome is not what is tested here (tests/tests/pick_and_place.rs is):
        // a run stopped by its timeout is recorded and closed the same way.
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            run_dir.join("summary.json").is_file(),
            "deftgrip run wrote no summary\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let files = read::expand(std::slice::from_ref(&run_dir)).unwrap();
        assert!(
            !files.is_empty(),
            "no recording in {}: {}",
            run_dir.display(),
            std::fs::read_to_string(run_dir.join("recorder.log")).unwrap_or_default()
        );
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap())
                .unwrap();
        Run {
            _dir: dir,
            run_dir,
            files,
            summary,
            recorder_inputs,
        }
    })
}

#[test]
fn a_recording_of_deftgrip_run_has_every_channel_schema_and_message() {
    let r = run();
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut schemas = BTreeMap::new();
    let mut last_stats = BTreeMap::new();
    let mut violations_counted = 0u64;
    for f in &r.files {
        let info = read::read_file(f, |m| -> Result<(), read::ReadError> {
            // Every message decodes to its deftgrip type (frames to header + pixels of the
            // camera's size).
            match m.topic {
                "camera/frame" => {
                    let (header, pixels) = read::decode_frame(m)?;
                    assert_eq!((header.width_px, header.height_px), (320, 256));
                    assert_eq!(pixels.len(), header.stride_bytes as usize * 256);
                }
                "supervisor/violation" => {
                    let v: serde_json::Value = serde_json::from_slice(m.data).unwrap();
                    let n = v["count"].as_u64().expect("a count per interval");
                    assert!(n >= 1, "{v}");
                    assert!(v["subject_name"].as_str().is_some(), "{v}");
                    violations_counted += n;
                }
                "tactile/sample" => {
                    read::decode::<shm_types::TactileSample>(m)?;
                }
                "slip/state" => {
                    read::decode::<shm_types::SlipState>(m)?;
                }
                _ => {}
            }
            Ok(())
        })
        .unwrap()
        .unwrap();
        assert!(info.complete, "{} was closed cleanly", f.display());
        assert!(info.stopped.is_none());
        assert!(info.attachments.contains_key("graph.toml"));
        for (t, n) in &info.per_topic {
            *per_topic.entry(t.clone()).or_insert(0) += n;
        }
        schemas.extend(info.schemas);
        last_stats = info
            .metadata
            .get("deftgrip.recorder.stats")
            .cloned()
            .expect("each file closes with the recorder's stats");
    }
    // Channels: every input of the recorder, and its own stats (violations only when the
    // supervisor published one).
    let mut expected: Vec<String> = r
        .recorder_inputs
        .iter()
        .filter(|t| {
            *t != "supervisor/violation" || last_stats["supervisor/violation.received"] != "0"
        })
        .cloned()
        .collect();
    expected.push("recorder/stats".into());
    expected.sort();
    let mut got: Vec<String> = per_topic.keys().cloned().collect();
    got.sort();
    assert_eq!(got, expected, "channels with messages");
    // Schemas Foxglove understands.
    for (topic, (name, encoding)) in &schemas {
        assert_eq!(encoding, "jsonschema", "{topic}");
        if topic == "camera/frame" {
            assert_eq!(name, "foxglove.CompressedImage");
        } else if topic == "supervisor/violation" {
            assert_eq!(name, "deftgrip.BudgetViolationCounts.v1");
        } else if topic != "recorder/stats" {
            match shm_types::service::find(topic).unwrap().payload {
                shm_types::service::Payload::Message(type_name) => {
                    assert_eq!(name, type_name, "{topic}");
                }
                shm_types::service::Payload::Frame => panic!("{topic} is a frame topic"),
            }
        }
    }
    // Counts against the supervisor's summary (it subscribes before anything starts, the
    // recorder a little later, and stops last but one).
    let topics = r.summary["topics"].as_array().unwrap();
    for t in &r.recorder_inputs {
        let received: u64 = last_stats[&format!("{t}.received")].parse().unwrap();
        let written: u64 = last_stats[&format!("{t}.written")].parse().unwrap();
        let gaps: u64 = last_stats[&format!("{t}.gaps")].parse().unwrap();
        let recorded = per_topic.get(t).copied().unwrap_or(0);
        assert_eq!(
            recorded, written,
            "{t}: the stats count what is in the files"
        );
        // The supervisor counts what it publishes itself apart from the topics it reads.
        if t == "supervisor/violation" {
            let published = r.summary["violations"].as_u64().unwrap();
            eprintln!(
                "{t}: supervisor published {published}, recorder received {received} in {recorded} counts, lost {gaps}"
            );
            assert_eq!(
                violations_counted, received,
                "every violation received is counted"
            );
            assert!(
                received + gaps <= published,
                "{t}: {received} + {gaps} lost of {published}"
            );
            assert!(
                recorded <= received,
                "{t}: {recorded} count messages for {received} violations"
            );
            continue;
        }
        let published = topics
            .iter()
            .find(|x| x["name"] == t.as_str())
            .map_or(0, |x| x["messages"].as_u64().unwrap());
        eprintln!("{t}: supervisor saw {published}, recorded {recorded}, lost {gaps}");
        assert!(
            recorded <= published + published / 50 + 2,
            "{t}: recorded {recorded} of {published}"
        );
        if published >= 100 {
            assert!(
                recorded * 10 >= published * 9,
                "{t}: recorded {recorded} of {published}"
            );
        }
        // Everything arrives at most at the world's 1 kHz and must be complete; frames are
        // compressed on the recorder's own thread and none is left out for it.
        if t != "camera/frame" {
            assert_eq!(gaps, 0, "{t}: the recorder lost messages");
        } else {
            assert_eq!(recorded, received, "every frame received is written");
        }
    }
    assert_eq!(last_stats["frames.codec"], "jpeg");
    assert_eq!(last_stats["frames.behind"], "0");
    assert_eq!(last_stats["frames.failed"], "0");
    eprintln!(
        "frames encoded {}, mean {} µs, p50 {} µs, p99 {} µs, max {} µs",
        last_stats["frames.encoded"],
        last_stats["frames.encode_mean_us"],
        last_stats["frames.encode_p50_us"],
        last_stats["frames.encode_p99_us"],
        last_stats["frames.encode_max_us"]
    );
    assert!(per_topic["camera/frame"] > 50);
    assert!(per_topic["grasp/phase"] >= 5);
    assert!(per_topic["recorder/stats"] >= 5);
    let log = std::fs::read_to_string(r.run_dir.join("recorder.log")).unwrap();
    eprintln!("{log}");
}

#[test]
fn replay_reproduces_the_recorded_regulator_output_bit_for_bit() {
    let r = run();
    let json = r.run_dir.join("replay.json");
    let out = Command::new(bin("deftgrip"))
        .arg("replay")
        .args(&r.files)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    eprintln!("{stdout}");
    assert!(
        out.status.success(),
        "deftgrip replay failed\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let slip = report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["topic"] == "slip/state")
        .unwrap();
    let recorded = slip["recorded"].as_u64().unwrap();
    let compared = slip["compared"].as_u64().unwrap();
    assert!(recorded > 100, "{recorded} slip states recorded");
    assert!(
        compared * 10 >= recorded * 9,
        "compared {compared} of {recorded}"
    );
    assert_eq!(slip["exact"], slip["compared"], "{slip:#}");
    for f in slip["fields"].as_array().unwrap() {
        assert_eq!(f["differing"], 0, "{f}");
    }
    let vision = report["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["topic"] == "vision/indexes")
        .expect("vision replayed");
    // From JPEG frames: every recorded index has its frame, decoded and replayed.
    assert!(vision["compared"].as_u64().unwrap() > 50, "{vision:#}");
}
