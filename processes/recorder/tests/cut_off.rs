//! A recording cut off anywhere is readable up to its last complete chunk: the real recorder
//! process SIGKILLed while it records, and a closed file cut at every 1000th byte.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bytemuck::Zeroable;
use recording::encode;
use recording::read;
use recording::stats::SessionStats;
use recording::writer::{ChannelDef, Recording, WriterOptions};
use shm_types::{Stamp, TactileSample};

fn bin(name: &str) -> PathBuf {
    let path = runtime::spawn::bin_dir().join(name);
    assert!(
        path.is_file(),
        "{} not found: build the binaries first (cargo build --release --workspace --bins) and set DEFTGRIP_BIN_DIR",
        path.display()
    );
    path
}

/// Kills what it holds when dropped, then removes the graph's shared memory, so a failing test
/// leaves no process and no file behind.
struct Reaper(Vec<Child>, String);

impl Drop for Reaper {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
        runtime::node::remove_graph_files(&self.1);
    }
}

fn spawn(graph: &Path, process: &str, kind: &str, prefix: &str, log: &Path) -> Child {
    let out = std::fs::File::create(log).unwrap();
    Command::new(bin(&format!("deftgrip-{kind}")))
        .arg("--graph")
        .arg(graph)
        .arg("--process")
        .arg(process)
        .env("DEFTGRIP_PREFIX", prefix)
        .stdin(Stdio::null())
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .spawn()
        .unwrap()
}

#[test]
fn a_sigkilled_recorder_leaves_a_file_readable_up_to_its_last_complete_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = format!("rec_kill_{}", std::process::id());
    let rec_dir = dir.path().join("rec");
    let graph = dir.path().join("kill.toml");
    std::fs::write(
        &graph,
        format!(
            r#"
[graph]
name = "recorder-kill"
prefix = "unused"

[[process]]
name = "producer"
kind = "smoke-producer"
period = "5 ms"
outputs = ["smoke/ping"]
[process.params]
count = 1000000
token = 7

[[process]]
name = "recorder"
kind = "recorder"
[[process.input]]
service = "smoke/ping"
[process.params]
dir = "{}"
chunk_kb = 4
flush_ms = 100
"#,
            rec_dir.display()
        ),
    )
    .unwrap();
    let mut procs = Reaper(Vec::new(), prefix.clone());
    procs.0.push(spawn(
        &graph,
        "producer",
        "smoke-producer",
        &prefix,
        &dir.path().join("producer.log"),
    ));
    procs.0.push(spawn(
        &graph,
        "recorder",
        "recorder",
        &prefix,
        &dir.path().join("recorder.log"),
    ));
    let file = rec_dir.join("recorder-000.mcap");
    // Record for a while: until the file holds several chunks.
    let until = Instant::now() + Duration::from_secs(20);
    while Instant::now() < until && std::fs::metadata(&file).map_or(0, |m| m.len()) < 40_000 {
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(230));
    let recorder = &mut procs.0[1];
    assert!(
        recorder.try_wait().unwrap().is_none(),
        "the recorder ended early: {}",
        std::fs::read_to_string(dir.path().join("recorder.log")).unwrap_or_default()
    );
    // std's Child::kill sends SIGKILL.
    recorder.kill().unwrap();
    let status = recorder.wait().unwrap();
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&status),
        Some(9)
    );
    let size = std::fs::metadata(&file).unwrap().len();

    let (seqs, info) = seqs_of(&file, "killed");
    assert!(!info.complete, "a killed recorder wrote no footer");
    assert!(
        seqs.len() >= 200,
        "{} messages read from a {size}-byte file",
        seqs.len()
    );
    // A gap-free run of the producer's sequence: nothing in the readable part is damaged.
    for w in seqs.windows(2) {
        assert_eq!(w[1], w[0] + 1, "sequence {} follows {}", w[1], w[0]);
    }
    assert!(info.attachments.contains_key("graph.toml"));
    assert!(info.metadata.contains_key("deftgrip.recording"));
    eprintln!(
        "killed after {} messages in a {size}-byte file; reading stopped: {:?}",
        seqs.len(),
        info.stopped
    );
}

fn sample(seq: u64) -> TactileSample {
    let mut s = TactileSample::zeroed();
    s.stamp = Stamp {
        seq,
        origin_ns: seq * 10_000_000,
        publish_ns: seq * 10_000_000 + 5_000,
        source: 1,
        epoch: 3,
    };
    s.n_tactels = 2;
    s.force_n[0] = seq as f32 * 0.01;
    s
}

#[test]
fn a_closed_file_cut_at_any_byte_reads_as_a_prefix_of_its_messages() {
    let dir = tempfile::tempdir().unwrap();
    let options = WriterOptions {
        dir: dir.path().to_path_buf(),
        name: "cut".into(),
        chunk_bytes: 4096,
        zstd: true,
        max_bytes: 0,
        max_duration_ns: 0,
    };
    let channels = vec![ChannelDef {
        topic: "tactile/sample".into(),
        schema_name: "deftgrip.TactileSample.v1".into(),
        schema: encode::schema::<TactileSample>(),
    }];
    let mut rec = Recording::new(options, channels, BTreeMap::new(), b"[graph]\n".to_vec());
    let path = rec.open(0).unwrap().to_path_buf();
    let mut buf = Vec::new();
    let n = 2000;
    for seq in 1..=n {
        encode::encode(&sample(seq), &mut buf);
        rec.write(0, seq, seq * 10_000_000, seq * 10_000_000, &buf)
            .unwrap();
    }
    rec.close(&SessionStats::default()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let (all, info) = seqs_of(&path, "whole");
    assert!(info.complete);
    assert_eq!(all, (1..=n).collect::<Vec<_>>());

    let cut = dir.path().join("cut.mcap");
    let mut last = 0;
    for at in (100..bytes.len()).step_by(1000) {
        std::fs::write(&cut, &bytes[..at]).unwrap();
        let (got, info) = seqs_of(&cut, &format!("cut at {at}"));
        assert!(!info.complete);
        assert_eq!(
            got,
            (1..=got.len() as u64).collect::<Vec<_>>(),
            "cut at {at}"
        );
        assert!(
            got.len() >= last,
            "cut at {at}: fewer messages than a shorter cut"
        );
        last = got.len();
    }
    assert!(
        last as u64 > n * 9 / 10,
        "the last cut read only {last} of {n}"
    );
}

/// The sequence numbers of the `TactileSample` messages (smoke pings, tactile samples).
fn seqs_of(path: &Path, what: &str) -> (Vec<u64>, read::FileInfo) {
    let mut seqs = Vec::new();
    let info = read::read_file(path, |m| -> Result<(), read::ReadError> {
        if m.topic != "recorder/stats" {
            let s: TactileSample = read::decode(m)?;
            seqs.push(s.stamp.seq);
        }
        Ok(())
    })
    .unwrap_or_else(|e| panic!("{what}: {e}"))
    .unwrap_or_else(|e| panic!("{what}: {e}"));
    (seqs, info)
}
