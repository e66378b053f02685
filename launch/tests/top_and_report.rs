//! `deftgrip top` attached to a live graph, and `deftgrip report` on a run folder that
//! `deftgrip run` wrote. The graph's process binaries must be built (`cargo build --release
//! --workspace --bins`); they are looked up in `DEFTGRIP_BIN_DIR`, else beside `deftgrip`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

fn deftgrip() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_deftgrip"));
    c.current_dir(Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap());
    c
}

fn graph_file(dir: &Path, from: &str, edit: impl Fn(&str, &mut toml::Table)) -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(root.join("graphs").join(from)).unwrap();
    let mut graph: toml::Table = toml::from_str(&text).unwrap();
    for p in graph["process"].as_array_mut().unwrap() {
        let p = p.as_table_mut().unwrap();
        let kind = p["kind"].as_str().unwrap().to_string();
        if let Some(params) = p.get_mut("params").and_then(|v| v.as_table_mut()) {
            edit(&kind, params);
        }
    }
    let path = dir.join(from);
    std::fs::write(&path, toml::to_string(&graph).unwrap()).unwrap();
    path
}

#[test]
fn top_attached_to_the_smoke_graph_shows_its_processes_rates_and_chain() {
    let dir = tempfile::tempdir().unwrap();
    // 600 samples at 100 Hz: the graph runs for about 6 s.
    let graph = graph_file(dir.path(), "smoke.toml", |_, params| {
        params.insert("count".into(), toml::Value::Integer(600));
    });
    let prefix = format!("top_{}", std::process::id());
    let mut run = deftgrip()
        .args(["run", "--timeout-s", "40", "--graph"])
        .arg(&graph)
        .env("DEFTGRIP_PREFIX", &prefix)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let out = deftgrip()
        .args(["top", "--snapshot-s", "2", "--size", "150", "30", "--graph"])
        .arg(&graph)
        .env("DEFTGRIP_PREFIX", &prefix)
        .output()
        .unwrap();
    let status = run.wait().unwrap();
    // The graph has ended: what iceoryx2 keeps of its prefix goes.
    runtime::node::remove_graph_files(&prefix);
    let screen = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "top failed: {}\n{screen}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(status.success(), "the smoke graph failed\n{screen}");
    let row = |needle: &str| {
        screen
            .lines()
            .find(|l| l.contains(needle))
            .unwrap_or_else(|| panic!("no {needle:?} on the screen\n{screen}"))
            .replace('│', " ")
    };
    for name in ["producer", "consumer"] {
        let r = row(&format!("{name}     smoke-{name}"));
        assert!(r.contains("running"), "{r}");
    }
    // smoke/ping at 100 Hz: the rate over the last 2 s is near 100 a second.
    let ping = row("smoke/ping ");
    let cols: Vec<&str> = ping.split_whitespace().collect();
    let at = cols.iter().position(|c| *c == "smoke/ping").unwrap();
    let rate: f64 = cols[at + 1].parse().unwrap();
    assert!((60.0..=140.0).contains(&rate), "{ping}");
    // The chain was measured from the stamps: more than a second's worth of samples.
    let chain = row("chain  ping → echo");
    let n: u64 = chain.split_whitespace().nth(4).unwrap().parse().unwrap();
    assert!(n > 100, "{chain}");
}

fn decode(path: &Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn report_of_a_one_pick_run_has_its_plots_and_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let graph = graph_file(dir.path(), "sim-cell.toml", |kind, params| match kind {
        "world" => {
            params.insert(
                "objects".into(),
                toml::Value::Array(vec!["boiled_egg_a".into()]),
            );
            // A jerk at the start of the transport's second segment makes the egg slip, so
            // that the run has corrective grip commands to plot and count: without a
            // disturbance a well-held egg may not slip at all.
            let jerk: toml::Table =
                toml::from_str("jerk_mm_s2 = 40000.0\njerk_ms = 50.0\njerk_segment = 2").unwrap();
            params.insert("disturbance".into(), toml::Value::Table(jerk));
        }
        "grasp" => {
            params.insert("picks".into(), toml::Value::Integer(1));
        }
        _ => {}
    });
    let run_dir = dir.path().join("run");
    let out = deftgrip()
        .args(["run", "--timeout-s", "50", "--graph"])
        .arg(&graph)
        .arg("--run-dir")
        .arg(&run_dir)
        .env("DEFTGRIP_PREFIX", format!("rep_{}", std::process::id()))
        .output()
        .unwrap();
    runtime::node::remove_graph_files(&format!("rep_{}", std::process::id()));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "deftgrip run failed\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(run_dir.join("series.json").is_file(), "{stdout}");

    let report_dir = dir.path().join("report");
    let out = deftgrip()
        .arg("report")
        .arg(&run_dir)
        .arg("--out")
        .arg(&report_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "deftgrip report failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    for png in [
        "forces.png",
        "slip.png",
        "indexes.png",
        "phases.png",
        "latency.png",
    ] {
        let (w, h, pixels) = decode(&report_dir.join(png));
        // latency.png has one panel per chain with data, plus one for the corrective commands
        // when the pick had any (a well-held egg may ride the jerk out).
        let least = if png == "latency.png" { 380 } else { 500 };
        assert!(w >= 1200 && h >= least, "{png}: {w}×{h}");
        // Non-trivial: a good share of the pixels is not the white background, in several
        // colours (lines of different series, axes, text).
        let px: Vec<&[u8]> = pixels.chunks(3).collect();
        let drawn = px.iter().filter(|p| p.iter().any(|&c| c < 200)).count();
        let mut colours: Vec<&[u8]> = px.clone();
        colours.sort();
        colours.dedup();
        assert!(drawn * 100 > px.len(), "{png}: only {drawn} drawn pixels");
        assert!(colours.len() > 20, "{png}: {} colours", colours.len());
    }

    let md = std::fs::read_to_string(report_dir.join("report.md")).unwrap();
    let picks: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("picks.json")).unwrap())
            .unwrap();
    let pick = &picks[0];
    let (_, latency_h, _) = decode(&report_dir.join("latency.png"));
    if pick["latency_samples"].as_u64().unwrap_or(0) > 0 {
        assert!(
            latency_h >= 680,
            "corrections measured but no panel: {latency_h}"
        );
    }
    let ok = pick["success"] == true && pick["damaged"] == false;
    assert!(
        md.contains(&format!(
            "{} of 1 picks succeeded without damage",
            u32::from(ok)
        )),
        "{md}"
    );
    let row = format!(
        "| boiled_egg_a | {} | {} | {:.2} | {} |",
        if pick["success"] == true { "yes" } else { "no" },
        if pick["damaged"] == true { "yes" } else { "no" },
        pick["peak_force_n"].as_f64().unwrap(),
        pick["slips_corrected"]
    );
    assert!(md.contains(&row), "{row} not in\n{md}");
    // The slip response chain: the count in report.md is the number of latencies kept in
    // series.json, beside the supervisor's count from its summary.
    let series: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("series.json")).unwrap())
            .unwrap();
    let chain = series["chains"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "slip response")
        .unwrap();
    let n = chain["latency_ms"]["v"].as_array().unwrap().len();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("summary.json")).unwrap())
            .unwrap();
    let sup = summary["chains"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "slip response")
        .unwrap();
    // The chain measures reactions to tactile samples: a pick whose egg rode the jerk out
    // without a correction has none, and neither has one whose every correction answered
    // vision (its origin is a frame's, not a sample's) — then the supervisor measured none
    // either. When the supervisor measured some, the observer must have kept them too.
    let corrected = pick["slips_corrected"].as_u64().unwrap_or(0) > 0;
    assert!(
        n > 0 || !corrected || sup["count"].as_u64() == Some(0),
        "corrections made, the supervisor measured {} chain latencies, the observer kept none",
        sup["count"]
    );
    let line = md
        .lines()
        .find(|l| l.starts_with("| slip response |"))
        .unwrap_or_else(|| panic!("no slip response row\n{md}"));
    let cols: Vec<&str> = line.split('|').map(str::trim).collect();
    assert_eq!(cols[2], n.to_string(), "{line}");
    assert_eq!(cols[8], sup["count"].to_string(), "{line}");
    // The observer reads the same messages as the supervisor: it measured (nearly) as many.
    let sup_n = sup["count"].as_u64().unwrap() as usize;
    assert!(
        n <= sup_n && n * 10 >= sup_n * 9,
        "observer {n}, supervisor {sup_n}"
    );
}
