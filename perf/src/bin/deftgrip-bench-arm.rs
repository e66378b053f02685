//! `deftgrip-bench-arm`: the real arm drivers (MG400 TCP/IP, UR RTDE) against their fake
//! controllers on 127.0.0.1, through the arm process's own connection code
//! ([`arm::driver::Link`]): how long from a move command to the first feedback that shows the
//! motion, and from a freeze to the stop reaching the controller, the tool at rest, and the
//! feedback showing it stopped. Each is set beside its limits, measured in the same run: the
//! controller's feedback period, and a raw TCP round trip on loopback (the floor of any command
//! to any controller on this machine).
//!
//! Writes `<out>/arm-<YYYY-MM-DD>.md` and `.json`.

use std::io::{BufRead, BufReader, Write};
use std::net::{IpAddr, Ipv4Addr, TcpListener, TcpStream};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use arm::controller::{Connector, ControllerMode, Pose, ToolPoint};
use arm::driver::{Link, LinkEvent, Request};
use arm::point::KinematicPoint;
use clap::Parser;
use runtime::monotonic_ns;
use runtime::stats::{Latency, Percentiles};
use serde::Serialize;

/// Latency of the arm drivers against their fake controllers.
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    /// Repetitions per protocol (each a move and a freeze).
    #[arg(long, default_value_t = 200)]
    reps: u32,
    /// Folder for the report.
    #[arg(long, default_value = "perf/results")]
    out: PathBuf,
}

const LOCAL: IpAddr = IpAddr::V4(Ipv4Addr::LOCALHOST);
const A: Pose = [300.0, -60.0, 100.0, 0.0, 0.0, 0.0];
const B: Pose = [300.0, 60.0, 100.0, 0.0, 0.0, 0.0];
/// Cruise speed of the measured moves, mm/s, and their acceleration.
const SPEED: f64 = 200.0;
const ACCEL: f64 = 4000.0;
/// The fakes' stop deceleration, mm/s² (a quick controlled stop).
const STOP_DECEL: f64 = 40_000.0;
const LIMIT: Duration = Duration::from_secs(5);

#[derive(Debug, Default, Serialize)]
struct Series {
    command_to_motion_feedback: Percentiles,
    freeze_to_stop_at_controller: Percentiles,
    freeze_to_at_rest: Percentiles,
    freeze_to_stopped_feedback: Percentiles,
    feedback_period_ms: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    date: String,
    machine: String,
    reps: u32,
    loopback_round_trip: Percentiles,
    mg400: Series,
    ur: Series,
}

enum Fake {
    Mg400(arm::mg400::FakeHandle),
    Ur(arm::ur::FakeHandle),
}

impl Fake {
    fn status(&self) -> arm::fake::FakeStatus {
        match self {
            Fake::Mg400(f) => f.status(),
            Fake::Ur(f) => f.status(),
        }
    }
}

fn start(protocol: &str) -> Result<(Fake, Box<dyn Connector>), String> {
    let point: Box<dyn ToolPoint> = Box::new(KinematicPoint::new(A, STOP_DECEL));
    let e = |e: std::io::Error| format!("{protocol} fake: {e}");
    Ok(match protocol {
        "mg400" => {
            let f = arm::mg400::FakeMg400::new(LOCAL, arm::mg400::Mg400Ports::EPHEMERAL, None)
                .spawn(point)
                .map_err(e)?;
            let c = Box::new(f.connector());
            (Fake::Mg400(f), c)
        }
        _ => {
            let f = arm::ur::FakeUr::start(LOCAL, 0, 0, None, point).map_err(e)?;
            let c = Box::new(arm::ur::UrConnector {
                rtde_port: f.rtde_port(),
                script_port: f.script_port(),
                ..arm::ur::UrConnector::new("127.0.0.1")
            });
            (Fake::Ur(f), c)
        }
    })
}

fn wait<T>(what: &str, mut f: impl FnMut() -> Option<T>) -> Result<T, String> {
    let until = Instant::now() + LIMIT;
    loop {
        if let Some(v) = f() {
            return Ok(v);
        }
        if Instant::now() > until {
            return Err(format!("no {what} within {LIMIT:?}"));
        }
        std::thread::sleep(Duration::from_micros(200));
    }
}

/// Uniform numbers in [0, 1) (xorshift64*), for the phase of each command.
struct Phase(u64);

impl Phase {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn measure(protocol: &str, reps: u32) -> Result<Series, String> {
    let (fake, connector) = start(protocol)?;
    let period = connector.feedback_period();
    let link = Link::start(connector);
    wait("connection", || match link.event() {
        Some(LinkEvent::Connected) => Some(()),
        Some(LinkEvent::ConnectFailed(e)) => {
            eprintln!("{protocol}: {e}; retrying");
            None
        }
        _ => None,
    })?;
    let mut phase = Phase(0x9e37_79b9_7f4a_7c15);
    let mut motion = Latency::new();
    let mut at_controller = Latency::new();
    let mut at_rest = Latency::new();
    let mut stopped_feedback = Latency::new();
    for i in 0..reps {
        let target = if i % 2 == 0 { B } else { A };
        // At rest first (and the newest feedback taken).
        wait("rest", || (!fake.status().moving).then_some(()))?;
        // A random phase against the feedback clock: the loop would otherwise lock onto it.
        std::thread::sleep(period * 2 + period.mul_f64(phase.next()));
        let _ = link.feedback();
        let t0 = monotonic_ns();
        link.send(Request::Move {
            target,
            speed_mm_s: SPEED,
            accel_mm_s2: ACCEL,
        });
        // Motion: the tool's speed in the feedback, not only its mode (a mode can lag the
        // tool on either side).
        let moving = wait("feedback showing motion", || {
            link.feedback().filter(|f| {
                let v = f.velocity_mm_s;
                f.received_ns > t0 && (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() > 0.5
            })
        })?;
        motion.record(moving.received_ns - t0);
        // Into the cruise, then the freeze, again at a random phase.
        std::thread::sleep(Duration::from_millis(150) + period.mul_f64(phase.next()));
        let stops = fake.status().stops;
        let t1 = monotonic_ns();
        link.send(Request::Stop);
        let s = wait("the stop at the controller", || {
            let s = fake.status();
            (s.stops > stops && s.last_stop_at_rest_ns.is_some_and(|r| r >= t1)).then_some(s)
        })?;
        at_controller.record(s.last_stop_ns.unwrap_or(t1).saturating_sub(t1));
        at_rest.record(s.last_stop_at_rest_ns.unwrap_or(t1).saturating_sub(t1));
        let f = wait("feedback showing the stop", || {
            link.feedback().filter(|f| {
                f.received_ns > t1
                    && f.mode != ControllerMode::Moving
                    && f.velocity_mm_s.iter().all(|v| v.abs() < 0.5)
            })
        })?;
        stopped_feedback.record(f.received_ns - t1);
    }
    drop(link);
    match fake {
        Fake::Mg400(f) => f.shutdown(),
        Fake::Ur(f) => f.shutdown(),
    }
    Ok(Series {
        command_to_motion_feedback: motion.percentiles(),
        freeze_to_stop_at_controller: at_controller.percentiles(),
        freeze_to_at_rest: at_rest.percentiles(),
        freeze_to_stopped_feedback: stopped_feedback.percentiles(),
        feedback_period_ms: period.as_secs_f64() * 1e3,
    })
}

/// A line sent and echoed back over loopback TCP with TCP_NODELAY: the floor of a command.
fn loopback_round_trip(reps: u32) -> Result<Percentiles, String> {
    let listener = TcpListener::bind((LOCAL, 0)).map_err(|e| e.to_string())?;
    let port = listener.local_addr().map_err(|e| e.to_string())?.port();
    let server = std::thread::spawn(move || {
        if let Ok((s, _)) = listener.accept() {
            let _ = s.set_nodelay(true);
            let mut w = s.try_clone().expect("a loopback socket clones");
            for line in BufReader::new(s).lines() {
                let Ok(line) = line else { break };
                if writeln!(w, "{line}").is_err() {
                    break;
                }
            }
        }
    });
    let s = TcpStream::connect((LOCAL, port)).map_err(|e| e.to_string())?;
    s.set_nodelay(true).map_err(|e| e.to_string())?;
    let mut w = s.try_clone().map_err(|e| e.to_string())?;
    let mut r = BufReader::new(s);
    let mut rtt = Latency::new();
    let mut line = String::new();
    for i in 0..reps * 10 {
        let t0 = monotonic_ns();
        writeln!(w, "MovL(300,{i},100,0)").map_err(|e| e.to_string())?;
        line.clear();
        r.read_line(&mut line).map_err(|e| e.to_string())?;
        rtt.record(monotonic_ns() - t0);
    }
    drop(w);
    drop(r);
    let _ = server.join();
    Ok(rtt.percentiles())
}

fn ms(ns: u64) -> String {
    format!("{:.2}", ns as f64 / 1e6)
}

fn row(out: &mut String, protocol: &str, what: &str, p: &Percentiles, limit: &str) {
    out.push_str(&format!(
        "| {protocol} | {what} | {} | {} | {} | {} | {limit} |\n",
        p.count,
        ms(p.p50_ns),
        ms(p.p99_ns),
        ms(p.max_ns)
    ));
}

fn markdown(r: &Report) -> String {
    let mut md = format!(
        "# The arm drivers against their fake controllers — {}\n\n\
         Machine: {}. `deftgrip-bench-arm --reps {}` (`./launch/deftgrip bench-arm` builds and runs it). \
         Each repetition sends a {SPEED:.0} mm/s move through the arm process's connection code \
         (`arm::driver::Link`: the command thread, the controller client, the feedback thread), then, \
         150 ms into it, a freeze; both at a random phase of the feedback clock. The fakes (`deftgrip-fake-mg400`, `deftgrip-fake-ur`) run in the \
         same process on 127.0.0.1 with a tool point that stops at {STOP_DECEL:.0} mm/s². Milliseconds.\n\n\
         | driver | from → to | n | p50 | p99 | max | limit in the same run |\n|---|---|---|---|---|---|---|\n",
        r.date, r.machine, r.reps
    );
    let lb = &r.loopback_round_trip;
    for (name, s) in [("mg400", &r.mg400), ("ur", &r.ur)] {
        let period = format!("feedback period {:.1} ms", s.feedback_period_ms);
        row(
            &mut md,
            name,
            "move command → first feedback showing motion",
            &s.command_to_motion_feedback,
            &period,
        );
        row(
            &mut md,
            name,
            "freeze → stop command at the controller",
            &s.freeze_to_stop_at_controller,
            &format!(
                "loopback round trip p50 {} / p99 {}",
                ms(lb.p50_ns),
                ms(lb.p99_ns)
            ),
        );
        row(
            &mut md,
            name,
            "freeze → tool point at rest (fake)",
            &s.freeze_to_at_rest,
            &period,
        );
        row(
            &mut md,
            name,
            "freeze → feedback showing it stopped",
            &s.freeze_to_stopped_feedback,
            &period,
        );
    }
    md.push_str(&format!(
        "\nLoopback TCP round trip (a line sent and echoed, TCP_NODELAY): n {}, p50 {} ms, p99 {} ms, max {} ms.\n\n\
         Reading: a command cannot show in feedback before the controller's next packet, so one feedback \
         period (8 ms for both: the MG400's fixed rate, RTDE at 125 Hz) is the limit of the first and last rows; \
         the freeze reaching the controller is bounded below by one round trip. The MG400 stop is a dashboard \
         `ResetRobot()` answered before the driver goes on; the UR stop is a command in the RTDE input registers \
         that the driver's URScript program acknowledges after `stopl`.\n",
        lb.count,
        ms(lb.p50_ns),
        ms(lb.p99_ns),
        ms(lb.max_ns)
    ));
    md
}

fn run(args: &Args) -> Result<PathBuf, String> {
    let loopback = loopback_round_trip(args.reps)?;
    let mg400 = measure("mg400", args.reps)?;
    let ur = measure("ur", args.reps)?;
    let report = Report {
        date: perf::machine::today(),
        machine: perf::machine::Machine::probe().summary(),
        reps: args.reps,
        loopback_round_trip: loopback,
        mg400,
        ur,
    };
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let base = args.out.join(format!("arm-{}", report.date));
    let md = markdown(&report);
    let json = serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?;
    for (ext, text) in [("md", &md), ("json", &json)] {
        let p = base.with_extension(ext);
        std::fs::write(&p, text).map_err(|e| format!("{}: {e}", p.display()))?;
    }
    println!("{md}");
    Ok(base.with_extension("md"))
}

fn main() -> ExitCode {
    runtime::process::init_logging_with("warn");
    match run(&Args::parse()) {
        Ok(p) => {
            println!("wrote {}", p.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("deftgrip-bench-arm: {e}");
            ExitCode::FAILURE
        }
    }
}
