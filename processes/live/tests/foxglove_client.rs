//! The live view of a real graph, read by a real WebSocket client speaking the Foxglove
//! protocol: the shipped simulated cell's world, camera and tactile sampler (their entries of
//! `launch/graphs/sim-cell.toml`) under the supervisor, with two live views, the shipped entry
//! (JPEG frames) and one sending raw frames. The client reads `serverInfo` and `advertise`,
//! subscribes to the frame and tactile channels and decodes what arrives: the frame's size and
//! pixels, the tactile sample's forces and stamp. A second client subscribes to the raw view
//! and never reads: the first still gets fresh samples from it, its loop loses no samples, and
//! the supervisor sees no fault. Nothing of the graph is left in shared memory.
//!
//! Needs the release binaries of the supervisor, world, camera and tactile processes beside
//! this test's (`cargo build --release -p deftgrip-supervisor -p deftgrip-world -p
//! deftgrip-camera -p deftgrip-tactile`), or in `DEFTGRIP_BIN_DIR`.

use std::collections::BTreeMap;
use std::io::ErrorKind;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use serde_json::{Value, json};
use shm_types::{FrameHeader, TactileSample};
use tungstenite::client::IntoClientRequest;
use tungstenite::http::HeaderValue;
use tungstenite::{Message, WebSocket};

/// The subprotocol the Foxglove SDK's server speaks (the older `foxglove.websocket.v1` is
/// refused by it), in the form with schemas inline in `advertise`.
const SUBPROTOCOL: &str = "foxglove.sdk.v1";

fn bin(name: &str) -> PathBuf {
    let path = runtime::spawn::bin_dir().join(name);
    assert!(
        path.is_file(),
        "{} not found: build the binaries first (cargo build --release -p deftgrip-supervisor \
         -p deftgrip-world -p deftgrip-camera -p deftgrip-tactile -p deftgrip-live, or \
         --workspace --bins) or set DEFTGRIP_BIN_DIR",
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

/// Pids of every process whose environment has `DEFTGRIP_PREFIX=<prefix>` (the supervisor
/// gives it to every child).
fn pids_with_prefix(prefix: &str) -> Vec<u32> {
    let needle = format!("DEFTGRIP_PREFIX={prefix}\0");
    let me = std::process::id();
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid != me
            && std::fs::read(format!("/proc/{pid}/environ"))
                .is_ok_and(|env| env.windows(needle.len()).any(|w| w == needle.as_bytes()))
        {
            pids.push(pid);
        }
    }
    pids
}

/// The supervised graph: stopped with SIGTERM (SIGKILL for whatever is left after 20 s) and its
/// files removed when dropped, so a failing test leaves no process and no file behind.
struct Graph {
    supervisor: Option<Child>,
    prefix: String,
}

impl Graph {
    /// Stops the graph: SIGTERM to the supervisor, which stops its children; waits for it.
    fn stop(&mut self) {
        let Some(mut sup) = self.supervisor.take() else {
            return;
        };
        runtime::spawn::signal(sup.id(), libc::SIGTERM);
        let until = Instant::now() + Duration::from_secs(20);
        while Instant::now() < until && sup.try_wait().ok().flatten().is_none() {
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = sup.kill();
        let _ = sup.wait();
        for _ in 0..2 {
            for pid in pids_with_prefix(&self.prefix) {
                runtime::spawn::signal(pid, libc::SIGKILL);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Graph {
    fn drop(&mut self) {
        self.stop();
        runtime::node::remove_graph_files(&self.prefix);
    }
}

/// Files of this user's iceoryx2 folder and `/dev/shm` whose names carry the graph's prefix.
fn files_left(prefix: &str) -> Vec<PathBuf> {
    let stem = runtime::node::file_prefix(prefix);
    let mut left = Vec::new();
    let root = runtime::node::graph_config(prefix)
        .map(|c| PathBuf::from(c.global.root_path().to_string()))
        .unwrap();
    let mut stack = vec![PathBuf::from(runtime::per_user::SHM_DIR), root];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).into_iter().flatten().flatten() {
            let path = e.path();
            if path.is_dir() && !dir.starts_with(runtime::per_user::SHM_DIR) {
                stack.push(path);
            } else if e.file_name().to_string_lossy().starts_with(&stem) {
                left.push(path);
            }
        }
    }
    left
}

/// The world, camera and tactile entries of the shipped sim-cell graph, its supervisor, its
/// live entry serving on a free port, and a second live entry sending raw frames. Inputs
/// nobody in this graph publishes are dropped (the graph file refuses them), and so are the
/// chains. Returns the graph and the node id of the tactile sampler.
fn graph_file(dir: &Path) -> (PathBuf, u32, toml::Table) {
    let text = std::fs::read_to_string(repo_root().join("launch/graphs/sim-cell.toml")).unwrap();
    let mut graph: toml::Table = toml::from_str(&text).unwrap();
    let keep = ["supervisor", "world", "camera", "tactile", "live"];
    let mut processes: Vec<toml::Table> = graph["process"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p.as_table().unwrap().clone())
        .filter(|p| keep.contains(&p["kind"].as_str().unwrap()))
        .collect();
    // One object: without the grasp's phases the world cannot tell when a pick ends.
    let world = processes
        .iter_mut()
        .find(|p| p["kind"].as_str() == Some("world"))
        .unwrap();
    world["params"].as_table_mut().unwrap().insert(
        "objects".into(),
        toml::Value::Array(vec!["boiled_egg_a".into()]),
    );
    // No job: the graph runs until the test stops it.
    let supervisor = processes
        .iter_mut()
        .find(|p| p["kind"].as_str() == Some("supervisor"))
        .unwrap();
    if let Some(params) = supervisor.get_mut("params").and_then(|p| p.as_table_mut()) {
        params.remove("job");
    }
    let live = processes
        .iter_mut()
        .find(|p| p["kind"].as_str() == Some("live"))
        .expect("launch/graphs/sim-cell.toml has a process of kind \"live\"");
    let params = live["params"].as_table_mut().unwrap();
    assert_eq!(
        params["bind"].as_str(),
        Some("127.0.0.1:8765"),
        "the shipped live view serves on Foxglove's default port, loopback only"
    );
    params.insert("bind".into(), "127.0.0.1:0".into());
    let mut raw = live.clone();
    raw.insert("name".into(), "live-raw".into());
    let params = raw["params"].as_table_mut().unwrap();
    params.insert("frames".into(), "raw".into());
    // A small queue, so a client that does not read fills it within the test.
    params.insert("backlog".into(), toml::Value::Integer(32));
    processes.push(raw);
    let published: Vec<String> = processes
        .iter()
        .filter_map(|p| p.get("outputs"))
        .flat_map(|o| o.as_array().unwrap().iter())
        .map(|o| o.as_str().unwrap().to_string())
        .collect();
    for p in &mut processes {
        if let Some(toml::Value::Array(inputs)) = p.get_mut("input") {
            inputs.retain(|i| {
                published
                    .iter()
                    .any(|s| Some(s.as_str()) == i["service"].as_str())
            });
        }
    }
    let tactile = processes
        .iter()
        .position(|p| p["kind"].as_str() == Some("tactile"))
        .unwrap() as u32;
    graph.insert(
        "process".into(),
        toml::Value::Array(processes.into_iter().map(toml::Value::Table).collect()),
    );
    graph.remove("chain");
    let path = dir.join("live-cell.toml");
    std::fs::write(&path, toml::to_string(&graph).unwrap()).unwrap();
    (path, tactile, graph)
}

/// Every log of the run folder, for a failure's message.
fn logs(run_dir: &Path) -> String {
    let mut out = String::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(run_dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "log" || e == "jsonl"))
        .collect();
    files.sort();
    for f in files {
        out += &format!(
            "--- {}\n{}\n",
            f.display(),
            std::fs::read_to_string(&f).unwrap_or_default()
        );
    }
    out
}

/// The port the live view `name` logs that it serves on.
fn port_of(run_dir: &Path, name: &str, until: Instant) -> u16 {
    let log = run_dir.join(format!("{name}.log"));
    loop {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        if let Some(port) = text
            .split_once("on ws://127.0.0.1:")
            .and_then(|(_, rest)| rest.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|p| p.parse().ok())
        {
            return port;
        }
        assert!(
            Instant::now() < until,
            "{name} logged no address to connect to\n{}",
            logs(run_dir)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// A Foxglove WebSocket client: its socket, the server's `serverInfo` and channels by topic.
struct Client {
    ws: WebSocket<TcpStream>,
    info: Value,
    channels: BTreeMap<String, Value>,
    /// The run folder, whose logs are shown when the test fails.
    run_dir: PathBuf,
}

impl Client {
    /// Connects, offers the SDK's subprotocol, and reads `serverInfo` and `advertise` until
    /// every topic of `topics` is advertised.
    fn connect(port: u16, topics: &[&str], run_dir: &Path) -> Client {
        let stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
        // Only to stop a hung test: every read below has a deadline of its own.
        stream
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let mut request = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .unwrap();
        request.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            HeaderValue::from_static(SUBPROTOCOL),
        );
        let (ws, response) = tungstenite::client(request, stream)
            .unwrap_or_else(|e| panic!("the WebSocket handshake on port {port} failed: {e}"));
        assert_eq!(
            response
                .headers()
                .get("sec-websocket-protocol")
                .and_then(|v| v.to_str().ok()),
            Some(SUBPROTOCOL)
        );
        let mut client = Client {
            ws,
            info: Value::Null,
            channels: BTreeMap::new(),
            run_dir: run_dir.to_path_buf(),
        };
        let until = Instant::now() + Duration::from_secs(20);
        while client.info.is_null() || !topics.iter().all(|t| client.channels.contains_key(*t)) {
            assert!(
                Instant::now() < until,
                "no serverInfo or no advertise of {topics:?}: {} {:?}",
                client.info,
                client.channels.keys()
            );
            let Message::Text(text) = client.ws.read().unwrap() else {
                continue;
            };
            let v: Value = serde_json::from_str(text.as_str()).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => client.info = v,
                Some("advertise") => {
                    for c in v["channels"].as_array().unwrap() {
                        let topic = c["topic"].as_str().unwrap().to_string();
                        client.channels.insert(topic, c.clone());
                    }
                }
                _ => {}
            }
        }
        client
    }

    /// Subscribes to `topics`; subscription `i` is `topics[i]`.
    fn subscribe(&mut self, topics: &[&str]) {
        let subscriptions: Vec<Value> = topics
            .iter()
            .enumerate()
            .map(|(i, t)| json!({"id": i, "channelId": self.channels[*t]["id"]}))
            .collect();
        let msg = json!({"op": "subscribe", "subscriptions": subscriptions});
        self.ws.send(Message::text(msg.to_string())).unwrap();
    }

    /// The next `messageData`: subscription id, log time, the message (JSON).
    fn next_data(&mut self, until: Instant) -> (u32, u64, Value) {
        loop {
            assert!(
                Instant::now() < until,
                "no messageData in time\n{}",
                logs(&self.run_dir)
            );
            let msg = match self.ws.read() {
                Ok(m) => m,
                Err(tungstenite::Error::Io(e))
                    if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) =>
                {
                    continue;
                }
                Err(e) => panic!("reading the WebSocket: {e}"),
            };
            let Message::Binary(b) = msg else {
                continue;
            };
            assert_eq!(b[0], 0x01, "a binary message other than messageData");
            let sub = u32::from_le_bytes(b[1..5].try_into().unwrap());
            let log_time = u64::from_le_bytes(b[5..13].try_into().unwrap());
            let v: Value = serde_json::from_slice(&b[13..])
                .unwrap_or_else(|e| panic!("subscription {sub}: not JSON: {e}"));
            return (sub, log_time, v);
        }
    }
}

fn bytes_of(v: &Value, key: &str) -> Vec<u8> {
    BASE64
        .decode(v[key].as_str().unwrap_or_else(|| panic!("no {key} in {v}")))
        .unwrap()
}

/// Checks a `tactile/sample` message against its own raw bytes and the graph; returns it.
fn check_tactile(v: &Value, log_time: u64, node: u32, n_tactels: u32) -> TactileSample {
    let s: TactileSample = bytemuck::pod_read_unaligned(&bytes_of(v, "raw"));
    assert_eq!(v["stamp"]["seq"], s.stamp.seq);
    assert_eq!(v["stamp"]["origin_ns"], s.stamp.origin_ns);
    assert_eq!(s.stamp.source, node, "the sampler's node id");
    assert_eq!(s.n_tactels, n_tactels);
    let forces = v["force_n"].as_array().unwrap();
    assert_eq!(forces.len(), n_tactels as usize);
    for (json, raw) in forces.iter().zip(s.forces()) {
        assert!(raw.is_finite() && raw.abs() < 100.0, "force {raw} N");
        assert!((json.as_f64().unwrap() - f64::from(*raw)).abs() < 1e-6);
    }
    let now = runtime::monotonic_ns();
    assert!(
        0 < s.stamp.origin_ns && s.stamp.origin_ns <= s.stamp.publish_ns,
        "{:?}",
        s.stamp
    );
    assert!(
        s.stamp.publish_ns <= log_time && log_time <= now,
        "publish {} ns, received by the live view {log_time} ns, now {now} ns",
        s.stamp.publish_ns
    );
    assert!(
        now - s.stamp.origin_ns < 10_000_000_000,
        "a sample captured {} s ago",
        (now - s.stamp.origin_ns) / 1_000_000_000
    );
    s
}

/// The frame header of a camera message, checked against the graph's camera size.
fn check_header(v: &Value, width: u32, height: u32) -> FrameHeader {
    let h: FrameHeader = bytemuck::pod_read_unaligned(&bytes_of(v, "header_raw"));
    assert_eq!((h.width_px, h.height_px), (width, height));
    assert_eq!(v["width"], width);
    assert_eq!(v["height"], height);
    assert_eq!(
        v["encoding"].as_str(),
        Some(recording::encode::image_encoding(h.pixel_format))
    );
    assert_eq!(v["stamp"]["seq"], h.stamp.seq);
    h
}

/// Pixels of a rendered scene: not one flat colour.
fn check_pixels(pixels: &[u8], h: &FrameHeader) {
    assert_eq!(pixels.len(), (h.stride_bytes * h.height_px) as usize);
    let (lo, hi) = pixels
        .iter()
        .fold((255u8, 0u8), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    assert!(hi - lo > 40, "a flat frame: pixels {lo}–{hi}");
}

#[test]
fn a_foxglove_client_sees_frames_and_tactile_samples_of_a_running_graph() {
    let dir = tempfile::tempdir().unwrap();
    let (graph_path, tactile_node, graph) = graph_file(dir.path());
    let prefix = format!("live_{}", std::process::id());
    let run_dir = dir.path().join("run");
    let log = std::fs::File::create(dir.path().join("supervisor.log")).unwrap();
    let mut g = Graph {
        supervisor: Some(
            Command::new(bin("deftgrip-supervisor"))
                .arg("--graph")
                .arg(&graph_path)
                .arg("--run-dir")
                .arg(&run_dir)
                // Only to stop a hung test; the test stops the graph itself.
                .args(["--duration-s", "120"])
                .env("DEFTGRIP_PREFIX", &prefix)
                .env("DEFTGRIP_BIN_DIR", runtime::spawn::bin_dir())
                .stdin(Stdio::null())
                .stdout(log.try_clone().unwrap())
                .stderr(log)
                .spawn()
                .unwrap(),
        ),
        prefix: prefix.clone(),
    };
    for kind in ["world", "camera", "tactile", "live"] {
        bin(&format!("deftgrip-{kind}"));
    }
    let of_kind = |kind: &str| {
        graph["process"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["kind"].as_str() == Some(kind))
            .unwrap()
            .clone()
    };
    let camera = &of_kind("camera")["params"];
    let (width, height) = (
        camera["width_px"].as_integer().unwrap() as u32,
        camera["height_px"].as_integer().unwrap() as u32,
    );
    let n_tactels = of_kind("tactile")["params"]["n_tactels"]
        .as_integer()
        .unwrap() as u32;
    let served: Vec<String> = of_kind("live")["input"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["service"].as_str().unwrap().to_string())
        .collect();
    assert!(served.contains(&"camera/frame".into()) && served.contains(&"tactile/sample".into()));

    let started = Instant::now();
    let until = started + Duration::from_secs(60);
    let topics = ["camera/frame", "tactile/sample"];

    // The shipped entry: JPEG frames.
    let port = port_of(&run_dir, "live", until);
    let mut client = Client::connect(port, &topics, &run_dir);
    assert_eq!(
        client.info["name"],
        format!("deftgrip {}", graph["graph"]["name"].as_str().unwrap())
    );
    assert_eq!(client.info["metadata"]["prefix"], prefix);
    assert_eq!(client.info["metadata"]["clock"], "CLOCK_MONOTONIC");
    let advertised: Vec<&String> = client.channels.keys().collect();
    let mut want: Vec<&String> = served.iter().collect();
    want.sort();
    assert_eq!(advertised, want, "one channel per input of the live entry");
    let frames = client.channels["camera/frame"].clone();
    assert_eq!(frames["schemaName"], recording::encode::COMPRESSED_IMAGE);
    assert_eq!(frames["encoding"], "json");
    let tactile = client.channels["tactile/sample"].clone();
    assert_eq!(tactile["schemaName"], "deftgrip.TactileSample.v1");
    assert_eq!(tactile["schemaEncoding"], "jsonschema");
    assert_eq!(
        tactile["schema"].as_str().unwrap().as_bytes(),
        recording::encode::schema::<TactileSample>(),
        "the recording's schema"
    );

    client.subscribe(&topics);
    let (mut frame, mut sample) = (None, None);
    let deadline = Instant::now() + Duration::from_secs(30);
    while frame.is_none() || sample.is_none() {
        let (sub, log_time, v) = client.next_data(deadline);
        match sub {
            0 => frame = Some(v),
            1 => sample = Some(check_tactile(&v, log_time, tactile_node, n_tactels)),
            _ => panic!("subscription {sub} was never made"),
        }
    }
    let frame = frame.unwrap();
    assert_eq!(frame["format"], "jpeg");
    let header = check_header(&frame, width, height);
    let pixels = recording::read::decompress_frame(&header, "jpeg", &bytes_of(&frame, "data"))
        .unwrap_or_else(|e| panic!("the JPEG frame does not decode: {e}"));
    check_pixels(&pixels, &header);
    let sample = sample.unwrap();
    eprintln!(
        "live: frame {} {}×{} ({} bytes of JPEG), tactile sample {} with forces {:?} N",
        header.frame_index,
        header.width_px,
        header.height_px,
        bytes_of(&frame, "data").len(),
        sample.stamp.seq,
        sample.forces()
    );
    drop(client);

    // The raw view: a client that subscribes and never reads, beside one that does.
    let port = port_of(&run_dir, "live-raw", until);
    let mut stalled = Client::connect(port, &topics, &run_dir);
    stalled.subscribe(&topics);
    let mut reader = Client::connect(port, &topics, &run_dir);
    assert_eq!(
        reader.channels["camera/frame"]["schemaName"],
        recording::encode::RAW_IMAGE
    );
    reader.subscribe(&topics);
    let watch_from = Instant::now();
    let deadline = watch_from + Duration::from_secs(30);
    let (mut raw_frames, mut samples, mut worst_age_ns) = (0u32, 0u32, 0u64);
    while watch_from.elapsed() < Duration::from_secs(6) {
        let (sub, log_time, v) = reader.next_data(deadline);
        if sub == 0 {
            if raw_frames == 0 {
                let h = check_header(&v, width, height);
                assert_eq!(v["step"], h.stride_bytes);
                check_pixels(&bytes_of(&v, "data"), &h);
            }
            raw_frames += 1;
        } else {
            let s = check_tactile(&v, log_time, tactile_node, n_tactels);
            samples += 1;
            // After the stalled client's queue has had time to fill.
            if watch_from.elapsed() > Duration::from_secs(3) {
                worst_age_ns = worst_age_ns.max(runtime::monotonic_ns() - s.stamp.origin_ns);
            }
        }
    }
    assert!(raw_frames >= 10, "{raw_frames} raw frames in 6 s");
    assert!(samples >= 200, "{samples} tactile samples in 6 s (100 Hz)");
    assert!(
        worst_age_ns < 1_000_000_000,
        "with a stalled client beside it, a sample reached the reading client {} ms after its capture",
        worst_age_ns / 1_000_000
    );
    drop(reader);
    drop(stalled);

    g.stop();
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap_or_default();
    for line in events.lines() {
        let e: Value = serde_json::from_str(line).unwrap();
        let process = e["process"].as_str().unwrap_or_default();
        assert!(
            !(e["kind"] == "fault" && process.starts_with("live")),
            "the supervisor saw a fault of a live view: {line}"
        );
    }
    let raw_log = std::fs::read_to_string(run_dir.join("live-raw.log")).unwrap();
    // The SDK's own line when a client's queue is full and its oldest message is dropped.
    assert!(
        raw_log.contains("outbox for client") && raw_log.contains("full"),
        "the stalled client's queue never filled:\n{raw_log}"
    );
    let line = raw_log
        .lines()
        .find(|l| l.contains("tactile/sample: received"))
        .unwrap_or_else(|| panic!("no summary of tactile/sample in\n{raw_log}"));
    let count = |key: &str| -> u64 {
        line.split_once(&format!("{key} "))
            .and_then(|(_, r)| r.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("no \"{key} N\" in {line}"))
    };
    let (received, lost) = (count("received"), count("lost"));
    assert!(
        received > 0 && lost * 20 <= received,
        "the raw view's loop lost {lost} of {} tactile samples: {line}",
        received + lost
    );
    for l in raw_log.lines().filter(|l| l.contains("outbox for client")) {
        eprintln!("{l}");
    }
    eprintln!("{line}");

    drop(g);
    let left = files_left(&prefix);
    assert!(left.is_empty(), "left in shared memory: {left:?}");
}
