//! The report: every figure of a run, its machine, command and date, as JSON and as Markdown.
//!
//! Sections follow issue 9: 1 small messages, 2 frames, 3 vision, 4 slip response, 5 memory.
//! A section a run could not measure (or was told to skip) says so in its place.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::cell::{SlipBench, VisionBench};
use crate::machine::Machine;
use crate::memory::{Resident, ServiceShm};
use runtime::stats::{Percentiles, us};

/// One measured variant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Series {
    /// Short name (`iceoryx2 wake-up`).
    pub name: String,
    /// How it was measured.
    pub method: String,
    /// One-way latency: sender's CLOCK_MONOTONIC stamp just before sending → receiver's clock
    /// just after the message passed its checks.
    pub one_way: Percentiles,
    /// Round trip / 2 (ping → echo back), as a cross-check; `None` where there is no round trip.
    pub half_round_trip: Option<Percentiles>,
    /// Messages or frames that arrived damaged or failed their checks.
    pub errors: u64,
}

/// Section 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MessageBench {
    /// Payload type and size.
    pub payload: String,
    /// Rounds the variants alternated in.
    pub rounds: u32,
    /// The variants.
    pub variants: Vec<Series>,
}

/// One frame size of section 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameSize {
    /// Payload bytes.
    pub bytes: usize,
    /// `64 KiB`, `1 MiB`, `3.93 MB (1280×1024×3)`.
    pub label: String,
    /// Loan, control copy, Unix socket copy, memcpy.
    pub variants: Vec<Series>,
}

/// Section 2.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameBench {
    /// Rounds the variants and sizes alternated in.
    pub rounds: u32,
    /// Per size.
    pub sizes: Vec<FrameSize>,
    /// p50(loan, largest) / p50(loan, smallest).
    pub flatness: f64,
    /// p50(Unix socket copy, largest) / p50(loan, largest).
    pub socket_over_loan: f64,
    /// p50(control copy, largest) / p50(loan, largest).
    pub control_over_loan: f64,
}

/// Resident memory of one process at one moment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResidentAt {
    /// Process (`deftgrip-bench`, `deftgrip-bench-peer`).
    pub process: String,
    /// When (`after setup`, `after warm-up`, `end`, `soak 60 s`).
    pub when: String,
    /// Seconds since the start of the run.
    pub at_s: f64,
    /// The figures.
    pub resident: Resident,
}

/// Section 5.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MemoryBench {
    /// Resident memory over the run.
    pub resident: Vec<ResidentAt>,
    /// Shared memory per service, with the frame service sized for 1280×1024×3.
    pub shared: Vec<ServiceShm>,
    /// Length of the soak (alternating wake-up messages and 1280×1024 frames), seconds.
    pub soak_s: f64,
    /// Growth of VmRSS per process from the end of warm-up to the end of the soak, KiB.
    pub growth_kib: Vec<(String, i64)>,
}

/// A target of issue 9, shown (never asserted).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Target {
    /// What is measured.
    pub what: String,
    /// The figure, formatted; `not measured` when the run could not measure it.
    pub measured: String,
    /// The goal.
    pub goal: String,
    /// `Some(true)` met, `Some(false)` missed, `None` not measured.
    pub met: Option<bool>,
    /// By how much it is met or missed.
    pub margin: String,
    /// For a miss: what limits it, from the figures of the same run.
    pub limit: Option<String>,
}

/// Everything one run of `deftgrip-bench` measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// UTC date, `YYYY-MM-DD`.
    pub date: String,
    /// UTC start time.
    pub started_at: String,
    /// Command line.
    pub command: String,
    /// `full` or `quick`.
    pub mode: String,
    /// Build profile of the benchmark binary.
    pub profile: String,
    /// The machine.
    pub machine: Machine,
    /// /proc/loadavg at the end.
    pub load_at_end: String,
    /// What the OS granted each side (CPU pinning).
    pub pinning: Vec<(String, String)>,
    /// Headline: the targets.
    pub targets: Vec<Target>,
    /// Section 1.
    pub messages: MessageBench,
    /// Section 2.
    pub frames: FrameBench,
    /// Section 5.
    pub memory: MemoryBench,
    /// Section 3.
    pub vision: VisionBench,
    /// Section 4.
    pub slip: SlipBench,
    /// Remarks on the conditions of the run.
    pub notes: Vec<String>,
    /// Wall time of the run, seconds.
    pub duration_s: f64,
}

fn percentile_row(out: &mut String, first: &str, name: &str, p: &Percentiles, errors: u64) {
    let _ = writeln!(
        out,
        "| {first}{name} | {} | {} | {} | {} | {} | {} | {errors} |",
        p.count,
        us(p.p50_ns),
        us(p.p99_ns),
        us(p.p999_ns),
        us(p.p9999_ns),
        us(p.max_ns)
    );
}

const PERCENTILE_HEADER: &str =
    "| samples | p50 µs | p99 µs | p99.9 µs | p99.99 µs | max µs | errors |";
const PERCENTILE_RULE: &str = "|---:|---:|---:|---:|---:|---:|---:|";

impl Report {
    /// The headline table (the targets), as Markdown.
    pub fn headline(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "| target | measured | goal | verdict |");
        let _ = writeln!(out, "|---|---:|---:|---|");
        for t in &self.targets {
            let verdict = match t.met {
                Some(true) => format!("met ({})", t.margin),
                Some(false) => format!("**missed** ({})", t.margin),
                None => "not measured".to_string(),
            };
            let _ = writeln!(
                out,
                "| {} | {} | {} | {verdict} |",
                t.what, t.measured, t.goal
            );
        }
        out
    }

    /// The whole report as Markdown.
    pub fn to_markdown(&self) -> String {
        let mut o = String::new();
        let m = &self.machine;
        let _ = writeln!(o, "# deftgrip latency benchmarks — {}\n", self.date);
        let _ = writeln!(o, "- Command: `{}`", self.command);
        let _ = writeln!(
            o,
            "- Started: {} ({} mode, {} build, {:.0} s)",
            self.started_at, self.mode, self.profile, self.duration_s
        );
        let _ = writeln!(
            o,
            "- Machine: {} cores, {}, kernel {}, {} MiB; {}",
            m.cores,
            m.cpu_model,
            m.kernel,
            m.memory_mib,
            m.virtualisation()
        );
        let _ = writeln!(
            o,
            "- Load average (1/5/15 min, tasks): {} at start, {} at end",
            m.load_at_start, self.load_at_end
        );
        for (who, grant) in &self.pinning {
            let _ = writeln!(o, "- {who}: {grant}");
        }
        for n in &self.notes {
            let _ = writeln!(o, "- {n}");
        }
        let _ = writeln!(o, "\n## Headline\n");
        o.push_str(&self.headline());
        let limits: Vec<&Target> = self.targets.iter().filter(|t| t.limit.is_some()).collect();
        if !limits.is_empty() {
            let _ = writeln!(o, "\nWhat limits the missed targets:\n");
            for t in limits {
                let _ = writeln!(
                    o,
                    "- *{}*: {}",
                    t.what,
                    t.limit.as_deref().unwrap_or_default()
                );
            }
        }

        let msg = &self.messages;
        let _ = writeln!(o, "\n## 1. Small messages between two processes\n");
        let _ = writeln!(
            o,
            "Payload {}. The variants alternate in {} rounds (the order rotates each round). \
             Latency is **one-way**: the sender's CLOCK_MONOTONIC just before sending → the receiver's \
             clock just after the message passed its input checks (both processes read the same clock); \
             the receiver returns its receive time in the echo. Round trip / 2 is shown as a cross-check.\n",
            msg.payload, msg.rounds
        );
        for s in &msg.variants {
            let _ = writeln!(o, "- **{}**: {}", s.name, s.method);
        }
        let _ = writeln!(
            o,
            "\nOne-way:\n\n| variant {PERCENTILE_HEADER}\n|---{PERCENTILE_RULE}"
        );
        for s in &msg.variants {
            percentile_row(&mut o, "", &s.name, &s.one_way, s.errors);
        }
        let _ = writeln!(
            o,
            "\nRound trip / 2:\n\n| variant {PERCENTILE_HEADER}\n|---{PERCENTILE_RULE}"
        );
        for s in &msg.variants {
            if let Some(h) = &s.half_round_trip {
                percentile_row(&mut o, "", &s.name, h, s.errors);
            }
        }

        let fr = &self.frames;
        let _ = writeln!(o, "\n## 2. Frames\n");
        let _ = writeln!(
            o,
            "One-way latency of a frame, sender's clock before the loan (or the write) → the receiver \
             holds the whole frame. The receiver busy-polls in every variant. Sizes and variants \
             alternate in {} rounds.\n",
            fr.rounds
        );
        if let Some(first) = fr.sizes.first() {
            for s in &first.variants {
                let _ = writeln!(o, "- **{}**: {}", s.name, s.method);
            }
        }
        let _ = writeln!(
            o,
            "\n| size | variant {PERCENTILE_HEADER}\n|---|---{PERCENTILE_RULE}"
        );
        for size in &fr.sizes {
            for s in &size.variants {
                percentile_row(
                    &mut o,
                    &format!("{} | ", size.label),
                    &s.name,
                    &s.one_way,
                    s.errors,
                );
            }
        }
        let _ = writeln!(
            o,
            "\n- Flatness p50(loan, 3.93 MB) / p50(loan, 64 KiB) = **{:.2}**\n\
             - Unix socket copy / loan at 3.93 MB (p50) = **{:.0}×**\n\
             - Control (copy inside the iceoryx2 path) / loan at 3.93 MB (p50) = **{:.0}×** — the benchmark tells a copy from a loan.",
            fr.flatness, fr.socket_over_loan, fr.control_over_loan
        );

        self.vision_markdown(&mut o);
        self.slip_markdown(&mut o);

        let mem = &self.memory;
        let _ = writeln!(o, "\n## 5. Memory\n");
        let _ = writeln!(
            o,
            "Resident memory from /proc/<pid>/status (KiB). `shmem` counts the pages of iceoryx2 \
             segments the process touched; they are shared, not per process. The soak alternates \
             wake-up messages and 1280×1024×3 frame loans for {:.0} s.\n",
            mem.soak_s
        );
        let _ = writeln!(
            o,
            "| process | when | at s | VmRSS | anon | file | shmem | VmHWM |\n|---|---|---:|---:|---:|---:|---:|---:|"
        );
        for r in &mem.resident {
            let x = &r.resident;
            let _ = writeln!(
                o,
                "| {} | {} | {:.1} | {} | {} | {} | {} | {} |",
                r.process,
                r.when,
                r.at_s,
                x.rss_kib,
                x.anon_kib,
                x.file_kib,
                x.shmem_kib,
                x.peak_kib
            );
        }
        let _ = writeln!(
            o,
            "\nGrowth of VmRSS from the end of warm-up to the end of the soak:\n"
        );
        for (p, g) in &mem.growth_kib {
            let _ = writeln!(o, "- {p}: {g:+} KiB");
        }
        let _ = writeln!(
            o,
            "\nShared memory per service (files under /dev/shm with the benchmark's prefix; `size` is \
             what is mapped, `allocated` what tmpfs backs with pages so far):\n\n\
             | service | files | samples per publisher | size MiB | allocated MiB |\n|---|---:|---:|---:|---:|"
        );
        shm_rows(&mut o, &mem.shared);
        self.graph_memory_markdown(&mut o);
        let _ = writeln!(o, "\nRegenerate with `{}`.", self.command);
        o
    }
}

fn ms(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1e6)
}

impl Report {
    fn vision_markdown(&self, o: &mut String) {
        let v = &self.vision;
        let _ = writeln!(o, "\n## 3. Vision\n");
        if v.stages.is_empty() && v.in_graph.is_none() {
            let _ = writeln!(
                o,
                "Not measured: {}",
                v.in_graph_error.as_deref().unwrap_or("no figures")
            );
            return;
        }
        let _ = writeln!(
            o,
            "Single-process loop: `vision::bench::run` (processes/vision/src/bench.rs), `Vision::step` over \
             synthetic frames of fingers closing on a textured object, rendered before the clock starts; \
             mean time per stage from the pipeline's own `stage_ns`, fps from the wall time of the whole loop.\n"
        );
        let _ = write!(o, "| size | frames | fps |");
        for n in &v.stage_names {
            let _ = write!(o, " {n} µs |");
        }
        let _ = writeln!(o, " total µs |");
        let _ = write!(o, "|---|---:|---:|");
        for _ in &v.stage_names {
            let _ = write!(o, "---:|");
        }
        let _ = writeln!(o, "---:|");
        for s in &v.stages {
            let _ = write!(
                o,
                "| {}×{} | {} | {:.0} |",
                s.width_px, s.height_px, s.frames, s.fps
            );
            for u in &s.stage_us {
                let _ = write!(o, " {u:.0} |");
            }
            let _ = writeln!(o, " {:.0} |", s.total_us);
        }
        if let Some(g) = &v.in_graph {
            let _ = writeln!(
                o,
                "\nInside the graph (`{}`: world and camera (sim) on CPU 0, vision on CPU 1, the camera asking \
                 for more frames than vision takes), {:.0} s after a 3 s warm-up, against the same code in this \
                 process's loop right after, and the rate the camera published at in the same window (its \
                 sequence numbers): vision in the graph cannot be faster than its camera:\n",
                g.graph, g.seconds
            );
            let _ = writeln!(
                o,
                "| where | size | fps | frames |\n|---|---|---:|---:|\n\
                 | in the graph (`vision/indexes` rate) | {w}×{h} | {:.0} | {} |\n\
                 | the camera in the graph (`camera/frame` rate) | {w}×{h} | {} | |\n\
                 | single-process loop | {w}×{h} | {:.0} | 300 |",
                g.fps,
                g.indexes,
                if g.camera_fps > 0.0 {
                    format!("{:.0}", g.camera_fps)
                } else {
                    "not measured".into()
                },
                g.single_process_fps,
                w = g.width_px,
                h = g.height_px
            );
            let _ = write!(
                o,
                "\nStage times inside the graph, mean over {} `graph/health` reports of the vision process (each \
                 carries its last step's timings):",
                g.health_reports
            );
            for (n, u) in v.stage_names.iter().zip(&g.stage_us) {
                let _ = write!(o, " {n} {u:.0} µs;");
            }
            let _ = writeln!(o, " total {:.0} µs.\n", g.stage_us.iter().sum::<f64>());
            let f = &g.frame_to_indexes;
            let _ = writeln!(
                o,
                "Frame capture (camera stamp) → `vision/indexes` published: p50 {} / p99 {} / max {} ms over {} frames.",
                ms(f.p50_ns),
                ms(f.p99_ns),
                ms(f.max_ns),
                f.count
            );
        }
        if let Some(e) = &v.in_graph_error {
            let _ = writeln!(o, "\nErrors: {e}");
        }
    }

    fn slip_markdown(&self, o: &mut String) {
        let s = &self.slip;
        let _ = writeln!(o, "\n## 4. Slip response in the multi-process graph\n");
        if s.runs.is_empty() {
            let _ = writeln!(o, "Not measured: {}", s.errors.join("; "));
            return;
        }
        let _ = writeln!(
            o,
            "Repeated short grasps on the simulated cell (`perf/graphs/slip-disturb.toml`, and \
             `slip-disturb-vision.toml` with camera and vision added on CPU 0): world (1 kHz) and arm on CPU 0, \
             tactile (100 Hz) → slip → grasp → actuator on CPU 1, each its own process over iceoryx2, started \
             with the supervisor's spawn code. The grasp phase machine picks a rigid ball (no damage) again and \
             again (`picks = 0`; the world presents it anew whenever a pick ends, `repeat_objects`): a 4 mm \
             approach, closing to F_des, the probing period, a short transport (5 mm lift, then 2 mm at 4 mm/s), \
             place, open. Every pick enters Transport with a new phase event, which resets the regulator's Σβ and \
             sets F_G = F_des (paper 001 eq. 9), so every hold starts from the same grip with nothing integrated. \
             While the object is held, the world pulls it along the pads (`pull_pulses`): {}. A pulse's \
             tangential load is above μ × the normal force of that moment, so it slips at whatever grip it finds, \
             and none is begun without room below the crush guard, so each is a slip the regulator must and can \
             correct. The first correction of a hold usually raises the grip past that room, so a hold has one or \
             two slips and the rate of slips is that of the pick cycle.\n\n\
             - **slip onset**: world truth `slip_speed_mm_s` ≥ {} mm/s while held, after ≥ {:.0} ms below it; \
             only onsets while the grasp is in Transport are judged (at the place pose the grasp relaxes the grip \
             on purpose: those onsets are counted apart), and only those at least {} ms before the end of the \
             window;\n\
             - **corrected**: the first `grasp/grip_command` with cause TactileSlip, originating at or after the \
             onset, with a force above the command in force at the onset, applied (`applied_ns` of the first \
             `actuator/state` reporting it) within {} ms of the onset and before the next onset;\n\
             - **never corrected**: every other judged onset; each is a budget miss (*at guard*: of these, the \
             ones whose grip was already the largest the run commanded);\n\
             - **detection**: onset → capture of the first tactile sample the regulator read as slip (β > 0 in \
             `slip/state`); **pipeline**: capture of the sample behind the corrective command → applied;\n\
             - **detector blind at onset**: the regulator had read slip, and so raised F_G, less than {} ms \
             before the onset: it was still blanking its buffers (50 ms after each increase) or refilling them \
             (m = 5 samples at 100 Hz);\n\
             - **raises without slip**: TactileSlip raises with no onset in the {} ms before them;\n\
             - **budget misses**: corrected after 80 ms, plus never corrected.\n",
            s.runs[0].protocol,
            s.threshold_mm_s,
            s.quiet_ms,
            crate::cell::SLIP_WINDOW_NS / 1_000_000,
            crate::cell::SLIP_WINDOW_NS / 1_000_000,
            crate::cell::DETECTOR_BLIND_NS / 1_000_000,
            crate::cell::SLIP_WINDOW_NS / 1_000_000
        );
        let _ = writeln!(
            o,
            "| run | s | transports | onsets | outside Transport | judged | corrected | never corrected | at guard | unresolved | blind at onset | 80 ms misses | raises without slip | vision fps | load before → after |\n\
             |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"
        );
        for r in &s.runs {
            let _ = writeln!(
                o,
                "| {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.0} | {} → {} |",
                r.label,
                r.seconds,
                r.transports,
                r.onsets,
                r.outside_transport,
                r.slips,
                r.corrected,
                r.uncorrected,
                r.at_guard,
                r.unresolved,
                r.after_raise,
                r.budget_misses,
                r.raises_without_slip,
                r.vision_fps,
                r.load[0],
                r.load[1]
            );
        }
        let _ = writeln!(
            o,
            "\nLatencies of the corrected slips, milliseconds (HdrHistogram):\n\n\
             | run | series | samples | p50 | p99 | p99.9 | p99.99 | max |\n\
             |---|---|---:|---:|---:|---:|---:|---:|"
        );
        for r in &s.runs {
            for (name, p) in [
                ("**onset → applied**", &r.onset_to_applied),
                (
                    "detector ready at onset: onset → applied",
                    &r.onset_to_applied_ready,
                ),
                (
                    "detector blind at onset: onset → applied",
                    &r.onset_to_applied_after_raise,
                ),
                (
                    "detection: onset → first sample read as slip",
                    &r.onset_to_detection,
                ),
                (
                    "onset → capture of the corrective command's sample",
                    &r.onset_to_capture,
                ),
                ("pipeline: capture → applied", &r.capture_to_applied),
            ] {
                let _ = writeln!(
                    o,
                    "| {} | {name} | {} | {} | {} | {} | {} | {} |",
                    r.label,
                    p.count,
                    ms(p.p50_ns),
                    ms(p.p99_ns),
                    ms(p.p999_ns),
                    ms(p.p9999_ns),
                    ms(p.max_ns)
                );
            }
        }
        let _ = writeln!(o);
        for r in &s.runs {
            let t = &r.tactile_spacing;
            let _ = writeln!(
                o,
                "- {}: `tactile/sample` capture stamps {} apart p50 / {} p99 / {} max ms over {} samples; {} \
                 more than 2 ms off the 10 ms period.",
                r.label,
                ms(t.p50_ns),
                ms(t.p99_ns),
                ms(t.max_ns),
                t.count,
                r.tactile_off_period
            );
        }
        let judged: u64 = s.runs.iter().map(|r| r.slips).sum();
        let corrected: u64 = s.runs.iter().map(|r| r.corrected).sum();
        let secs: f64 = s.runs.iter().map(|r| r.seconds).sum();
        let _ = writeln!(
            o,
            "\n{judged} judged slips ({corrected} corrected) in {secs:.0} s of measurement; the section took \
             {:.0} s of wall time ({:.1} min) for both configurations, start-up and shut-down of the graphs \
             included.",
            s.wall_s,
            s.wall_s / 60.0
        );
        for r in &s.runs {
            if r.observer_gaps.iter().any(|&g| g > 0) {
                let _ = writeln!(
                    o,
                    "\n- {}: the observer lost messages (truth, commands, states): {:?}; onsets next to a truth gap \
                     are counted as unresolved.",
                    r.label, r.observer_gaps
                );
            }
        }
        for r in &s.runs {
            let _ = writeln!(
                o,
                "\n- {}: the graph logged {} warnings or errors; the grasp machine sent a motion command \
                 again {} times because the arm had not started moving within `arm_ack_ms`.",
                r.label, r.warning_count, r.arm_resends
            );
            for w in &r.warnings {
                let _ = writeln!(o, "  - `{}`", w.replace('`', "'"));
            }
            if r.warning_count > r.warnings.len() as u64 {
                let _ = writeln!(
                    o,
                    "  - … {} more",
                    r.warning_count - r.warnings.len() as u64
                );
            }
        }
        if !s.errors.is_empty() {
            let _ = writeln!(o, "\nErrors: {}", s.errors.join("; "));
        }
    }

    /// Section 5's part on the graph processes, sampled through the slip runs.
    fn graph_memory_markdown(&self, o: &mut String) {
        for r in self.slip.runs.iter().filter(|r| !r.memory.is_empty()) {
            let frame = if r.frame_px[0] > 0 {
                format!(", camera frames {}×{}", r.frame_px[0], r.frame_px[1])
            } else {
                String::new()
            };
            let last = r.memory.iter().map(|m| m.at_s).fold(0.0, f64::max);
            let _ = writeln!(
                o,
                "\n### The graph's processes, slip run {} ({}{frame})\n\n\
                 Every process of `{}` read every {} s through the {:.0} s run; growth is from the first \
                 sample after {:.0} s of warm-up to the last, at {:.0} s (KiB). `anon` is heap and stacks, \
                 where a leak would show; `shmem` is pages of iceoryx2 segments touched for the first time \
                 (a frame publisher cycles through its loan slots, so its subscribers touch new slots \
                 for a while), which VmRSS counts too.\n\n\
                 | process | VmRSS after warm-up | VmRSS at end | growth | anon growth | shmem growth | VmHWM | shmem at end |\n\
                 |---|---:|---:|---:|---:|---:|---:|---:|",
                r.label,
                r.graph,
                r.graph,
                crate::cell::MEMORY_EVERY.as_secs(),
                r.seconds,
                crate::cell::MEMORY_WARM_UP_S,
                last
            );
            for (name, warm, end) in r.memory_growth() {
                let _ = writeln!(
                    o,
                    "| {name} | {} | {} | {:+} | {:+} | {:+} | {} | {} |",
                    warm.rss_kib,
                    end.rss_kib,
                    end.rss_kib as i64 - warm.rss_kib as i64,
                    end.anon_kib as i64 - warm.anon_kib as i64,
                    end.shmem_kib as i64 - warm.shmem_kib as i64,
                    end.peak_kib,
                    end.shmem_kib
                );
            }
            if r.shared.is_empty() {
                continue;
            }
            let _ = writeln!(
                o,
                "\nShared memory per service of that graph at the end of the run:\n\n\
                 | service | files | samples per publisher | size MiB | allocated MiB |\n|---|---:|---:|---:|---:|"
            );
            shm_rows(o, &r.shared);
        }
    }
}

/// Rows of a shared-memory table, with the total.
fn shm_rows(o: &mut String, shared: &[ServiceShm]) {
    for s in shared {
        let _ = writeln!(
            o,
            "| {} | {} | {} | {:.2} | {:.2} |",
            s.service,
            s.files.len(),
            s.publisher_samples
                .iter()
                .map(ToString::to_string)
                .collect::<Vec<_>>()
                .join(", "),
            s.size_bytes as f64 / 1_048_576.0,
            s.allocated_bytes as f64 / 1_048_576.0
        );
    }
    let total: u64 = shared.iter().map(|s| s.size_bytes).sum();
    let alloc: u64 = shared.iter().map(|s| s.allocated_bytes).sum();
    let _ = writeln!(
        o,
        "| **total** | | | {:.2} | {:.2} |",
        total as f64 / 1_048_576.0,
        alloc as f64 / 1_048_576.0
    );
}
