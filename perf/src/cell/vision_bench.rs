//! Section 3: vision per stage (one process) and inside the graph (world, camera, vision).

use super::*;

/// Names of vision's stages, in `vision::stage` order.
pub const STAGE_NAMES: [&str; vision::stage::COUNT] =
    ["HSV", "threshold", "contours", "flow (LK)", "indexes"];

/// Per-stage time of the single-process loop at one frame size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VisionStages {
    /// Frame width, pixels.
    pub width_px: u32,
    /// Frame height, pixels.
    pub height_px: u32,
    /// Frames processed.
    pub frames: u32,
    /// Frames per second over the run (wall time, including the per-frame header work).
    pub fps: f64,
    /// Mean time per stage, microseconds, in [`STAGE_NAMES`] order.
    pub stage_us: Vec<f64>,
    /// Sum of the stage means, microseconds.
    pub total_us: f64,
}

/// Vision inside the graph (world + camera + vision processes).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VisionInGraph {
    /// Graph file.
    pub graph: String,
    /// Frame size.
    pub width_px: u32,
    /// Frame size.
    pub height_px: u32,
    /// Measured window, seconds (after a warm-up).
    pub seconds: f64,
    /// vision/indexes messages in the window.
    pub indexes: u64,
    /// Their rate, per second.
    pub fps: f64,
    /// Health reports of the vision process in the window.
    pub health_reports: u64,
    /// Mean stage times over those reports (each carries the last step's), microseconds.
    pub stage_us: Vec<f64>,
    /// Frame capture (camera stamp) → indexes published.
    pub frame_to_indexes: Percentiles,
    /// The same code in this process's loop at the same size, right after (fps).
    pub single_process_fps: f64,
    /// Frames the camera published in the window, per second (its sequence numbers: a frame
    /// this observer did not see still counts). Vision cannot go faster than this.
    #[serde(default)]
    pub camera_fps: f64,
}

/// Section 3.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VisionBench {
    /// Stage names.
    pub stage_names: Vec<String>,
    /// 640×480 and 1280×1024 in one process.
    pub stages: Vec<VisionStages>,
    /// Inside the graph.
    pub in_graph: Option<VisionInGraph>,
    /// Why the in-graph run is missing, if it is.
    pub in_graph_error: Option<String>,
}

/// The single-process loop at `width × height`.
pub fn vision_stages(width_px: u32, height_px: u32, frames: u32) -> Result<VisionStages> {
    let r = vision::bench::run(width_px, height_px, frames)
        .map_err(|e| anyhow!("vision bench {width_px}×{height_px}: {e}"))?;
    Ok(VisionStages {
        width_px,
        height_px,
        frames: r.frames,
        fps: r.fps,
        stage_us: r.stage_us.to_vec(),
        total_us: r.stage_us.iter().sum(),
    })
}

/// Vision inside the graph: `seconds` after `warm_up`, then the single-process loop.
pub fn vision_in_graph(path: &Path, warm_up: Duration, seconds: Duration) -> Result<VisionInGraph> {
    let mut started = Started::start(path)?;
    let vision_id = started
        .graph
        .processes
        .iter()
        .position(|p| p.kind == "vision")
        .ok_or_else(|| anyhow!("{}: no vision process", path.display()))?
        as u32;
    let spec = &started.graph.processes[vision_id as usize];
    let dims: Dims = started
        .graph
        .params(spec)
        .map_err(|e| anyhow!("vision params: {e}"))?;
    let (w, h) = (dims.width_px, dims.height_px);
    let node = Node::open(&started.graph.prefix, "deftgrip-bench-observer", 900)
        .map_err(|e| anyhow!("{e}"))?;
    let indexes: Input<VisionIndexes> =
        Input::new(&node, service::VISION_INDEXES, None).map_err(|e| anyhow!("{e}"))?;
    let health: Input<Health> =
        Input::new(&node, service::HEALTH, None).map_err(|e| anyhow!("{e}"))?;
    let frames = FrameInput::new(&node, service::CAMERA_FRAME, None).map_err(|e| anyhow!("{e}"))?;
    // The camera's first and last sequence numbers seen in the window.
    let mut camera_seq: Option<(u64, u64)> = None;
    let begin = Instant::now();
    let mut latency = Latency::new();
    let mut count = 0u64;
    let mut reports = 0u64;
    let mut sums = [0f64; vision::stage::COUNT];
    let mut window_start: Option<Instant> = None;
    loop {
        let now = monotonic_ns();
        let measuring = begin.elapsed() >= warm_up;
        if measuring && window_start.is_none() {
            window_start = Some(Instant::now());
        }
        if window_start.is_some_and(|s| s.elapsed() >= seconds) {
            break;
        }
        while let Some(i) = indexes.receive(now).map_err(|e| anyhow!("{e}"))? {
            if measuring {
                count += 1;
                latency.record(i.stamp.publish_ns.saturating_sub(i.stamp.origin_ns));
            }
        }
        while let Some(m) = health.receive(now).map_err(|e| anyhow!("{e}"))? {
            if measuring && m.stamp.source == vision_id && m.stage_ns.iter().any(|&s| s > 0) {
                reports += 1;
                for (s, &ns) in sums.iter_mut().zip(&m.stage_ns) {
                    *s += f64::from(ns) / 1000.0;
                }
            }
        }
        if let Some(f) = frames.latest(now).map_err(|e| anyhow!("{e}"))?
            && measuring
        {
            let seq = f.user_header().stamp.seq;
            camera_seq = Some(camera_seq.map_or((seq, seq), |(first, _)| (first, seq)));
        }
        started.check_running()?;
        std::thread::sleep(Duration::from_millis(1));
    }
    let secs = window_start.map_or(0.0, |s| s.elapsed().as_secs_f64());
    drop(frames);
    drop(indexes);
    drop(health);
    drop(node);
    started.stop()?;
    let single = vision_stages(w, h, 300)?;
    Ok(VisionInGraph {
        graph: display(path),
        width_px: w,
        height_px: h,
        seconds: secs,
        indexes: count,
        fps: count as f64 / secs.max(1e-9),
        health_reports: reports,
        stage_us: sums.iter().map(|s| s / reports.max(1) as f64).collect(),
        frame_to_indexes: latency.percentiles(),
        single_process_fps: single.fps,
        camera_fps: camera_seq.map_or(0.0, |(first, last)| (last - first) as f64 / secs.max(1e-9)),
    })
}
