//! A real arm's driver: deftgrip's arm commands (the approach, `Run` along the configured
//! waypoints, `MoveTo`, `Retreat`, freeze and resume) turned into straight-line moves of a
//! [`Controller`](crate::controller::Connector), and the controller's feedback turned into
//! `arm/state`.
//!
//! Two parts:
//!
//! - [`Motion`], plain logic: the trajectory from the graph's params, the segment being run,
//!   the workspace and limit checks every target passes before it is sent, progress and arrival
//!   from the feedback, and the faults (a lost connection, a feedback gap longer than
//!   `feedback_gap_periods` periods, a controller error or protective stop, a refused move).
//! - [`Link`], the connection: one thread that connects (and reconnects after a loss, without
//!   moving: nothing is re-sent after a reconnect) and sends commands, one that reads feedback.
//!   The arm's step never blocks on the network.
//!
//! A fault abandons the segment in progress: after it clears the arm stays where it is until a
//! new command comes, and a `Resume` of the supervisor lifts the freeze without moving. A
//! freeze without a fault (the connection and controller fine throughout) keeps the segment,
//! and `Resume` sends its target again.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{self, Receiver, RecvTimeoutError, Sender};
use serde::Deserialize;
use shm_types::{ArmCommand, ArmCommandKind, ArmMode, ArmState, Stamp};

use crate::controller::{Connector, ControllerError, ControllerMode, Feedback, Pose};

/// A waypoint after the grasp pose, as an offset from it (as the simulated cell's are).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WaypointParams {
    /// Its name, for logs ("P1").
    #[serde(default)]
    pub name: String,
    /// x, y, z offset from the grasp pose P0, mm.
    pub offset_mm: [f64; 3],
    /// Cruise speed to it, mm/s.
    pub speed_mm_s: f64,
    /// Acceleration, mm/s².
    pub accel_mm_s2: f64,
}

/// The pick's trajectory (paper 000 Fig. 13): the pre-grasp pose `approach_height_mm` above the
/// grasp pose P0, P0, then the waypoints.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryParams {
    /// P0: x, y, z (mm), rx, ry, rz (rad) in the controller's base frame.
    pub grasp_pose: [f64; 6],
    /// Height of the pre-grasp pose above P0, mm.
    pub approach_height_mm: f64,
    /// Approach speed, mm/s.
    pub approach_speed_mm_s: f64,
    /// Approach acceleration, mm/s².
    pub approach_accel_mm_s2: f64,
    /// Waypoints P1, P2, … (segments 1, 2, …).
    pub waypoints: Vec<WaypointParams>,
}

/// What every target must stay within.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitParams {
    /// Lower corner x, y, z of the workspace box, mm.
    pub workspace_min_mm: [f64; 3],
    /// Upper corner x, y, z, mm.
    pub workspace_max_mm: [f64; 3],
    /// Largest Cartesian speed a command may ask, mm/s.
    pub max_speed_mm_s: f64,
    /// Largest acceleration, mm/s².
    pub max_accel_mm_s2: f64,
}

/// Why the driver would not send a target.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LimitError {
    /// Outside the workspace box.
    #[error(
        "target ({:.1}, {:.1}, {:.1}) mm is outside the workspace box ({:.1}, {:.1}, {:.1})–({:.1}, {:.1}, {:.1}) mm",
        target[0], target[1], target[2], min[0], min[1], min[2], max[0], max[1], max[2]
    )]
    Workspace {
        /// The target, mm.
        target: [f64; 3],
        /// The box's lower corner.
        min: [f64; 3],
        /// Its upper corner.
        max: [f64; 3],
    },
    /// Faster than the limit.
    #[error("speed {asked:.1} mm/s is above the limit of {limit:.1} mm/s")]
    Speed {
        /// Asked.
        asked: f64,
        /// The limit.
        limit: f64,
    },
    /// A larger acceleration than the limit.
    #[error("acceleration {asked:.1} mm/s² is above the limit of {limit:.1} mm/s²")]
    Accel {
        /// Asked.
        asked: f64,
        /// The limit.
        limit: f64,
    },
    /// NaN or infinite.
    #[error("target or speed is not finite")]
    NonFinite,
}

impl LimitParams {
    /// Checks one move before it is sent.
    pub fn check(&self, target: &Pose, speed: f64, accel: f64) -> Result<(), LimitError> {
        if !target.iter().all(|v| v.is_finite()) || !speed.is_finite() || !accel.is_finite() {
            return Err(LimitError::NonFinite);
        }
        let (min, max) = (self.workspace_min_mm, self.workspace_max_mm);
        if (0..3).any(|i| target[i] < min[i] || target[i] > max[i]) {
            return Err(LimitError::Workspace {
                target: [target[0], target[1], target[2]],
                min,
                max,
            });
        }
        if speed > self.max_speed_mm_s {
            return Err(LimitError::Speed {
                asked: speed,
                limit: self.max_speed_mm_s,
            });
        }
        if accel > self.max_accel_mm_s2 {
            return Err(LimitError::Accel {
                asked: accel,
                limit: self.max_accel_mm_s2,
            });
        }
        Ok(())
    }

    /// The box itself is a box and the limits are positive.
    pub fn validate(&self) -> Result<(), String> {
        let ok = (0..3).all(|i| {
            self.workspace_min_mm[i].is_finite()
                && self.workspace_max_mm[i].is_finite()
                && self.workspace_min_mm[i] < self.workspace_max_mm[i]
        });
        if !ok {
            return Err(format!(
                "workspace_min_mm {:?} must be below workspace_max_mm {:?} on every axis",
                self.workspace_min_mm, self.workspace_max_mm
            ));
        }
        if !(self.max_speed_mm_s > 0.0 && self.max_accel_mm_s2 > 0.0) {
            return Err(format!(
                "max_speed_mm_s ({}) and max_accel_mm_s2 ({}) must be positive",
                self.max_speed_mm_s, self.max_accel_mm_s2
            ));
        }
        Ok(())
    }
}

/// One leg of the trajectory: the poses and speeds of segment `index`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Leg {
    index: u32,
    from: Pose,
    to: Pose,
    speed: f64,
    accel: f64,
}

/// A request for the connection thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Request {
    /// A straight-line move.
    Move {
        /// Target pose.
        target: Pose,
        /// mm/s.
        speed_mm_s: f64,
        /// mm/s².
        accel_mm_s2: f64,
    },
    /// The controller's stop.
    Stop,
}

/// The arm's logic over a controller: what to send, what to report.
#[derive(Debug, Clone)]
pub struct Motion {
    /// Pre-grasp, P0 and waypoints (P0 and the waypoints with the corrective offset).
    poses: Vec<Pose>,
    base_poses: Vec<Pose>,
    speeds: Vec<(f64, f64)>,
    limits: LimitParams,
    /// The leg being run (kept through a freeze without a fault).
    leg: Option<Leg>,
    /// Last segment run, for MoveTo's speeds and `ArmState::segment`.
    last_segment: u32,
    run_until: u32,
    frozen: bool,
    /// A move was sent after this time: feedback from before it says nothing of its progress.
    sent_ns: u64,
    done: bool,
    /// The controller reported the current leg moving at least once.
    seen_moving: bool,
    last: Option<Feedback>,
    last_velocity: [f64; 3],
    accel: [f64; 3],
    /// Commands refused by the limits so far.
    pub refused: u64,
}

/// Distance at which a move counts as arrived, mm.
pub const ARRIVED_MM: f64 = 1.0;

/// A move the controller has not started this long after it was sent is given up, ns.
pub const START_TIMEOUT_NS: u64 = 2_000_000_000;

fn dist3(a: &Pose, b: &Pose) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

impl Motion {
    /// The driver's logic for `trajectory` within `limits`.
    pub fn new(trajectory: &TrajectoryParams, limits: &LimitParams) -> Motion {
        let p0 = trajectory.grasp_pose;
        let mut pre = p0;
        pre[2] += trajectory.approach_height_mm;
        let mut poses = vec![pre, p0];
        let mut speeds = vec![(
            trajectory.approach_speed_mm_s,
            trajectory.approach_accel_mm_s2,
        )];
        for w in &trajectory.waypoints {
            let mut p = p0;
            for (v, o) in p.iter_mut().zip(w.offset_mm) {
                *v += o;
            }
            poses.push(p);
            speeds.push((w.speed_mm_s, w.accel_mm_s2));
        }
        Motion {
            base_poses: poses.clone(),
            poses,
            speeds,
            limits: limits.clone(),
            leg: None,
            last_segment: 0,
            run_until: 0,
            frozen: false,
            sent_ns: 0,
            done: false,
            seen_moving: false,
            last: None,
            last_velocity: [0.0; 3],
            accel: [0.0; 3],
            refused: 0,
        }
    }

    /// The configured poses (pre-grasp, P0, waypoints), for checks.
    pub fn configured_poses(&self) -> &[Pose] {
        &self.base_poses
    }

    /// Every configured pose and speed within the limits (for `deftgrip check`).
    pub fn check_trajectory(&self) -> Result<(), String> {
        for (i, p) in self.base_poses.iter().enumerate() {
            let (s, a) = self.speeds[i.saturating_sub(1).min(self.speeds.len() - 1)];
            let name = match i {
                0 => "the pre-grasp pose".to_string(),
                1 => "the grasp pose P0".to_string(),
                k => format!("waypoint {}", k - 1),
            };
            self.limits
                .check(p, s, a)
                .map_err(|e| format!("{name}: {e}"))?;
        }
        Ok(())
    }

    /// Number of segments (approach + waypoints).
    pub fn segments(&self) -> u32 {
        (self.poses.len() - 1) as u32
    }

    /// The pose the arm is at, as last read (the pre-grasp pose before any feedback).
    fn here(&self) -> Pose {
        self.last.map_or(self.poses[0], |f| f.pose)
    }

    /// Applies a command passed by the gate at `now_ns`; returns the request to send, if any,
    /// or why the command was refused.
    pub fn command(&mut self, cmd: &ArmCommand, now_ns: u64) -> Result<Option<Request>, String> {
        let kind = ArmCommandKind::try_from(cmd.kind).map_err(|_| "unknown kind".to_string())?;
        let t = cmd.target.map(f64::from);
        let leg = match kind {
            ArmCommandKind::Freeze => {
                self.frozen = true;
                return Ok(Some(Request::Stop));
            }
            ArmCommandKind::Resume => {
                self.frozen = false;
                let Some(leg) = self.leg else {
                    return Ok(None);
                };
                // The leg starts over from where the freeze stopped it: until the controller
                // takes the move again it reports rest short of the target, which must read as
                // "not started yet", not as "stopped by something else".
                self.start(leg, now_ns);
                return Ok(Some(self.request(&leg)));
            }
            ArmCommandKind::Run => {
                if cmd.segment >= self.segments() {
                    return Err(format!(
                        "segment {} does not exist: the trajectory has segments 0–{}",
                        cmd.segment,
                        self.segments() - 1
                    ));
                }
                if cmd.segment == 0 {
                    // target[0..3]: the corrective offset of P0 and the waypoints after it,
                    // target[3..6] a rotation added to their orientation (paper 002 §IV-B).
                    for (pose, base) in self.poses.iter_mut().zip(&self.base_poses).skip(1) {
                        for ((v, b), o) in pose.iter_mut().zip(base).zip(t) {
                            *v = b + o;
                        }
                    }
                }
                self.run_until = if cmd.segment == 0 {
                    0
                } else {
                    self.segments() - 1
                };
                self.leg_to(cmd.segment, self.poses[cmd.segment as usize + 1], None)
            }
            ArmCommandKind::MoveTo => {
                let mut to = self.leg.map_or(self.here(), |l| l.to);
                to[..3].copy_from_slice(&t[..3]);
                self.run_until = self.last_segment;
                self.leg_to(self.last_segment, to, positive(cmd.speed_mm_s))
            }
            ArmCommandKind::Retreat => {
                // target[0]: distance straight back along the approach (up, from P0 to the
                // pre-grasp pose); target[1], target[2]: a lateral x, y shift (002 §IV-B).
                let mut to = self.here();
                let up = self.poses[0][2] - self.poses[1][2];
                let d = t[0].abs() * up.signum();
                to[0] += t[1];
                to[1] += t[2];
                to[2] += d;
                self.run_until = 0;
                self.leg_to(0, to, positive(cmd.speed_mm_s))
            }
        };
        if let Err(e) = self.limits.check(&leg.to, leg.speed, leg.accel) {
            self.refused += 1;
            return Err(e.to_string());
        }
        if self.frozen {
            return Err("the arm is frozen".into());
        }
        self.start(leg, now_ns);
        Ok(Some(self.request(&leg)))
    }

    fn leg_to(&self, index: u32, to: Pose, speed: Option<f64>) -> Leg {
        let (s, a) = self
            .speeds
            .get(index as usize)
            .copied()
            .unwrap_or(self.speeds[0]);
        Leg {
            index,
            from: self.here(),
            to,
            speed: speed.unwrap_or(s),
            accel: a,
        }
    }

    fn start(&mut self, leg: Leg, now_ns: u64) {
        self.leg = Some(leg);
        self.last_segment = leg.index;
        self.sent_ns = now_ns;
        self.done = false;
        self.seen_moving = false;
    }

    fn request(&self, leg: &Leg) -> Request {
        Request::Move {
            target: leg.to,
            speed_mm_s: leg.speed,
            accel_mm_s2: leg.accel,
        }
    }

    /// A fault: the segment in progress is abandoned; nothing moves again without a new
    /// command.
    pub fn abandon(&mut self) {
        self.leg = None;
    }

    /// Takes a feedback packet; returns the next leg's request when a leg of a run arrived and
    /// the run goes on.
    pub fn feedback(&mut self, f: Feedback) -> Option<Request> {
        if let Some(prev) = self.last {
            let dt = f.received_ns.saturating_sub(prev.received_ns) as f64 / 1e9;
            if dt > 0.0 {
                for i in 0..3 {
                    self.accel[i] = (f.velocity_mm_s[i] - self.last_velocity[i]) / dt;
                }
            }
        }
        self.last_velocity = f.velocity_mm_s;
        self.last = Some(f);
        if self.leg.is_none()
            && !self.frozen
            && f.mode != ControllerMode::Moving
            && dist3(&f.pose, &self.poses[0]) < ARRIVED_MM
        {
            // At rest at the pre-grasp pose: ready for the next approach (segment 0, idle),
            // whatever ran before (a cell brings the arm back between picks).
            self.last_segment = 0;
            self.done = false;
        }
        let leg = self.leg?;
        if self.frozen || f.received_ns <= self.sent_ns {
            return None;
        }
        let off = dist3(&f.pose, &leg.to);
        if f.mode == ControllerMode::Moving {
            self.seen_moving = true;
            return None;
        }
        if off >= ARRIVED_MM {
            if self.seen_moving {
                // The controller moved, and is at rest short of the target: something else
                // stopped it (its pendant, a reset of the cell). The leg is over; nothing
                // resends it.
                tracing::warn!(
                    "segment {} ended {off:.1} mm short of its target: the controller stopped it",
                    leg.index
                );
                self.leg = None;
            } else if f.received_ns > self.sent_ns + START_TIMEOUT_NS {
                tracing::error!(
                    "segment {}: the controller did not start the move within {} ms",
                    leg.index,
                    START_TIMEOUT_NS / 1_000_000
                );
                self.leg = None;
            }
            return None;
        }
        if leg.index < self.run_until {
            let next = leg.index + 1;
            let leg = Leg {
                from: leg.to,
                ..self.leg_to(next, self.poses[next as usize + 1], None)
            };
            if let Err(e) = self.limits.check(&leg.to, leg.speed, leg.accel) {
                // Checked when the graph was loaded; a corrective offset can move a waypoint out.
                tracing::error!("segment {next} refused: {e}");
                self.refused += 1;
                self.leg = None;
                self.done = true;
                return None;
            }
            self.start(leg, f.received_ns);
            return Some(self.request(&leg));
        }
        self.leg = None;
        self.done = true;
        None
    }

    /// `arm/state` from the newest feedback; `faulted` reports mode Fault.
    pub fn state(&self, faulted: bool) -> Option<ArmState> {
        let f = self.last?;
        let mut s: ArmState = bytemuck::Zeroable::zeroed();
        s.stamp = Stamp::captured_at(f.received_ns);
        s.pose = f.pose.map(|v| v as f32);
        s.velocity_mm_s = f.velocity_mm_s.map(|v| v as f32);
        s.accel_mm_s2 = self.accel.map(|v| v as f32);
        s.segment = self.last_segment;
        s.progress = match self.leg {
            Some(l) => {
                let length = dist3(&l.from, &l.to);
                if length > 0.0 {
                    (1.0 - dist3(&f.pose, &l.to) / length).clamp(0.0, 1.0) as f32
                } else {
                    1.0
                }
            }
            None if self.done => 1.0,
            None => 0.0,
        };
        let mode = if faulted {
            ArmMode::Fault
        } else if self.frozen {
            ArmMode::Frozen
        } else if self.leg.is_some() {
            ArmMode::Moving
        } else if self.done {
            ArmMode::Done
        } else {
            ArmMode::Idle
        };
        s.mode = mode.code();
        Some(s)
    }
}

fn positive(v: f32) -> Option<f64> {
    (v > 0.0).then_some(f64::from(v))
}

/// What the connection thread tells the arm.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkEvent {
    /// Connected (again), the arm readied, nothing moved.
    Connected,
    /// A connection attempt failed.
    ConnectFailed(ControllerError),
    /// The connection was lost (or a command timed out); the thread reconnects.
    Lost(ControllerError),
    /// The controller refused a command.
    Refused(ControllerError),
}

/// The newest feedback, shared with the reader thread.
#[derive(Debug, Default)]
struct Newest {
    feedback: Mutex<Option<Feedback>>,
}

/// The connection to a controller: a thread that connects, reconnects and sends, and one that
/// reads feedback.
#[derive(Debug)]
pub struct Link {
    requests: Sender<Request>,
    events: Receiver<LinkEvent>,
    newest: Arc<Newest>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    period: Duration,
}

/// Pause between connection attempts.
pub const RECONNECT_EVERY: Duration = Duration::from_millis(250);

impl Link {
    /// Starts connecting to `connector`'s controller.
    pub fn start(connector: Box<dyn Connector>) -> Link {
        let (requests, rx) = channel::bounded(64);
        let (tx, events) = channel::unbounded();
        let newest = Arc::new(Newest::default());
        let stop = Arc::new(AtomicBool::new(false));
        let period = connector.feedback_period();
        let thread = {
            let (newest, stop) = (newest.clone(), stop.clone());
            std::thread::Builder::new()
                .name("arm-link".into())
                .spawn(move || link_thread(&*connector, &rx, &tx, &newest, &stop))
                .expect("the arm's link thread starts")
        };
        Link {
            requests,
            events,
            newest,
            stop,
            thread: Some(thread),
            period,
        }
    }

    /// The controller's feedback period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// Queues a request (dropped with a warning if the link thread is 64 behind).
    pub fn send(&self, r: Request) {
        if self.requests.try_send(r).is_err() {
            tracing::warn!("arm link busy: {r:?} dropped");
        }
    }

    /// The next event of the link thread, if any.
    pub fn event(&self) -> Option<LinkEvent> {
        self.events.try_recv().ok()
    }

    /// The newest feedback, taken (`None` when none came since the last call).
    pub fn feedback(&self) -> Option<Feedback> {
        self.newest.feedback.lock().ok()?.take()
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn link_thread(
    connector: &dyn Connector,
    requests: &Receiver<Request>,
    events: &Sender<LinkEvent>,
    newest: &Arc<Newest>,
    stop: &Arc<AtomicBool>,
) {
    let period = connector.feedback_period();
    while !stop.load(Ordering::Acquire) {
        let (mut commands, mut feedback) = match connector.connect() {
            Ok(halves) => halves,
            Err(e) => {
                let _ = events.send(LinkEvent::ConnectFailed(e));
                // Requests made while disconnected are void: nothing moves after a reconnect.
                while requests.try_recv().is_ok() {}
                std::thread::sleep(RECONNECT_EVERY);
                continue;
            }
        };
        while requests.try_recv().is_ok() {}
        let _ = events.send(LinkEvent::Connected);
        let alive = Arc::new(AtomicBool::new(true));
        let reader = {
            let (alive, stop, newest, events) =
                (alive.clone(), stop.clone(), newest.clone(), events.clone());
            std::thread::Builder::new()
                .name("arm-feedback".into())
                .spawn(move || {
                    while alive.load(Ordering::Acquire) && !stop.load(Ordering::Acquire) {
                        match feedback.next(period * 2) {
                            Ok(Some(f)) => {
                                if let Ok(mut slot) = newest.feedback.lock() {
                                    *slot = Some(f);
                                }
                            }
                            Ok(None) => {}
                            Err(e) => {
                                if alive.swap(false, Ordering::AcqRel) {
                                    let _ = events.send(LinkEvent::Lost(e));
                                }
                            }
                        }
                    }
                })
                .expect("the arm's feedback thread starts")
        };
        while alive.load(Ordering::Acquire) && !stop.load(Ordering::Acquire) {
            let r = match requests.recv_timeout(Duration::from_millis(20)) {
                Ok(r) => r,
                Err(RecvTimeoutError::Timeout) => continue,
                Err(RecvTimeoutError::Disconnected) => break,
            };
            let result = match r {
                Request::Move {
                    target,
                    speed_mm_s,
                    accel_mm_s2,
                } => commands.move_linear(target, speed_mm_s, accel_mm_s2),
                Request::Stop => commands.stop(),
            };
            match result {
                Ok(()) => {}
                Err(e @ ControllerError::Refused { .. }) => {
                    let _ = events.send(LinkEvent::Refused(e));
                }
                Err(e) => {
                    if alive.swap(false, Ordering::AcqRel) {
                        let _ = events.send(LinkEvent::Lost(e));
                    }
                }
            }
        }
        alive.store(false, Ordering::Release);
        drop(commands);
        let _ = reader.join();
        if let Ok(mut slot) = newest.feedback.lock() {
            *slot = None;
        }
        if !stop.load(Ordering::Acquire) {
            std::thread::sleep(RECONNECT_EVERY);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bytemuck::Zeroable;

    fn trajectory() -> (TrajectoryParams, LimitParams) {
        let wp = |offset_mm| WaypointParams {
            name: String::new(),
            offset_mm,
            speed_mm_s: 250.0,
            accel_mm_s2: 3000.0,
        };
        (
            TrajectoryParams {
                grasp_pose: [300.0, 0.0, 40.0, 0.0, 0.0, 0.0],
                approach_height_mm: 60.0,
                approach_speed_mm_s: 60.0,
                approach_accel_mm_s2: 500.0,
                waypoints: vec![wp([0.0, 0.0, 60.0]), wp([120.0, 0.0, 60.0])],
            },
            LimitParams {
                workspace_min_mm: [100.0, -200.0, 5.0],
                workspace_max_mm: [450.0, 200.0, 250.0],
                max_speed_mm_s: 300.0,
                max_accel_mm_s2: 5000.0,
            },
        )
    }

    fn cmd(kind: ArmCommandKind, segment: u32, target: [f32; 3]) -> ArmCommand {
        let mut c = ArmCommand::zeroed();
        c.kind = kind.code();
        c.segment = segment;
        c.target[..3].copy_from_slice(&target);
        c
    }

    fn at(pose: Pose, mode: ControllerMode, t: u64) -> Feedback {
        Feedback {
            pose,
            velocity_mm_s: [0.0; 3],
            mode,
            received_ns: t,
        }
    }

    fn target(r: Option<Request>) -> Pose {
        match r {
            Some(Request::Move { target, .. }) => target,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn a_run_goes_leg_by_leg_through_the_waypoints_and_reports_done_at_the_last() {
        let (t, l) = trajectory();
        let mut m = Motion::new(&t, &l);
        m.feedback(at(m.configured_poses()[0], ControllerMode::Ready, 1));
        // The approach with a corrective offset of +3 mm in x.
        let r = m
            .command(&cmd(ArmCommandKind::Run, 0, [3.0, 0.0, 0.0]), 10)
            .unwrap();
        assert_eq!(target(r)[..3], [303.0, 0.0, 40.0]);
        // Feedback from before the command, at rest, says nothing of it.
        assert_eq!(
            m.feedback(at(
                [303.0, 0.0, 40.0, 0.0, 0.0, 0.0],
                ControllerMode::Ready,
                5
            )),
            None
        );
        let s = m.state(false).unwrap();
        assert_eq!((s.mode, s.segment), (ArmMode::Moving.code(), 0));
        m.feedback(at(
            [303.0, 0.0, 70.0, 0.0, 0.0, 0.0],
            ControllerMode::Moving,
            20,
        ));
        assert!((m.state(false).unwrap().progress - 0.5).abs() < 1e-3);
        assert_eq!(
            m.feedback(at(
                [303.0, 0.0, 40.2, 0.0, 0.0, 0.0],
                ControllerMode::Ready,
                30
            )),
            None
        );
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Done.code());
        // The transport: segment 1 then 2, offset kept.
        let r = m
            .command(&cmd(ArmCommandKind::Run, 1, [0.0; 3]), 40)
            .unwrap();
        assert_eq!(target(r)[..3], [303.0, 0.0, 100.0]);
        let next = m.feedback(at(
            [303.0, 0.0, 100.0, 0.0, 0.0, 0.0],
            ControllerMode::Ready,
            50,
        ));
        assert_eq!(target(next)[..3], [423.0, 0.0, 100.0]);
        let s = m.state(false).unwrap();
        assert_eq!((s.mode, s.segment), (ArmMode::Moving.code(), 2));
        assert_eq!(
            m.feedback(at(
                [423.0, 0.0, 100.0, 0.0, 0.0, 0.0],
                ControllerMode::Ready,
                60
            )),
            None
        );
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Done.code());
        assert!(
            m.command(&cmd(ArmCommandKind::Run, 3, [0.0; 3]), 70)
                .is_err()
        );
        // Back at the pre-grasp pose (the cell brought it there): idle before segment 0.
        m.feedback(at(
            [300.0, 0.0, 100.3, 0.0, 0.0, 0.0],
            ControllerMode::Ready,
            80,
        ));
        let s = m.state(false).unwrap();
        assert_eq!((s.mode, s.segment), (ArmMode::Idle.code(), 0));
    }

    #[test]
    fn targets_outside_the_box_or_too_fast_are_refused_with_their_coordinates() {
        let (t, l) = trajectory();
        let mut m = Motion::new(&t, &l);
        m.feedback(at(m.configured_poses()[0], ControllerMode::Ready, 1));
        let e = m
            .command(&cmd(ArmCommandKind::MoveTo, 0, [500.0, 0.0, 50.0]), 2)
            .unwrap_err();
        assert!(e.contains("(500.0, 0.0, 50.0) mm is outside"), "{e}");
        let mut fast = cmd(ArmCommandKind::MoveTo, 0, [300.0, 0.0, 50.0]);
        fast.speed_mm_s = 400.0;
        let e = m.command(&fast, 3).unwrap_err();
        assert!(
            e.contains("speed 400.0 mm/s is above the limit of 300.0"),
            "{e}"
        );
        assert_eq!(m.refused, 2);
        // A correction that takes P0 below the box is refused too.
        let e = m
            .command(&cmd(ArmCommandKind::Run, 0, [0.0, 0.0, -40.0]), 4)
            .unwrap_err();
        assert!(e.contains("outside the workspace"), "{e}");
        assert!(m.check_trajectory().is_ok());
        let mut low = l.clone();
        low.workspace_min_mm[2] = 50.0;
        let e = Motion::new(&t, &low).check_trajectory().unwrap_err();
        assert!(e.starts_with("the grasp pose P0:"), "{e}");
    }

    #[test]
    fn after_a_resume_the_controller_at_rest_short_of_the_target_has_not_yet_taken_the_move() {
        let (t, l) = trajectory();
        let mut m = Motion::new(&t, &l);
        let p0 = m.configured_poses()[0];
        m.feedback(at(p0, ControllerMode::Ready, 1));
        m.command(&cmd(ArmCommandKind::Run, 0, [0.0; 3]), 2)
            .unwrap();
        // Halfway down the approach when the freeze stops it.
        let half = [300.0, 0.0, 70.0, 0.0, 0.0, 0.0];
        m.feedback(at(half, ControllerMode::Moving, 3));
        m.command(&cmd(ArmCommandKind::Freeze, 0, [0.0; 3]), 4)
            .unwrap();
        m.feedback(at(half, ControllerMode::Ready, 5));
        let r = m
            .command(&cmd(ArmCommandKind::Resume, 0, [0.0; 3]), 6)
            .unwrap();
        assert_eq!(target(r)[..3], [300.0, 0.0, 40.0]);
        // Feedback sent before the controller acted on the resent move: still at rest there.
        m.feedback(at(half, ControllerMode::Ready, 7));
        let s = m.state(false).unwrap();
        assert_eq!(
            (s.mode, s.segment),
            (ArmMode::Moving.code(), 0),
            "the leg goes on"
        );
        m.feedback(at(
            [300.0, 0.0, 55.0, 0.0, 0.0, 0.0],
            ControllerMode::Moving,
            8,
        ));
        m.feedback(at(
            [300.0, 0.0, 40.1, 0.0, 0.0, 0.0],
            ControllerMode::Ready,
            9,
        ));
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Done.code());
    }

    #[test]
    fn a_freeze_keeps_the_leg_for_resume_but_a_fault_abandons_it() {
        let (t, l) = trajectory();
        let mut m = Motion::new(&t, &l);
        m.feedback(at(m.configured_poses()[0], ControllerMode::Ready, 1));
        m.command(&cmd(ArmCommandKind::Run, 0, [0.0; 3]), 2)
            .unwrap();
        assert_eq!(
            m.command(&cmd(ArmCommandKind::Freeze, 0, [0.0; 3]), 3),
            Ok(Some(Request::Stop))
        );
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Frozen.code());
        // Frozen: new motion refused; resume sends the leg's target again.
        assert!(
            m.command(&cmd(ArmCommandKind::MoveTo, 0, [300.0, 0.0, 80.0]), 4)
                .is_err()
        );
        let r = m
            .command(&cmd(ArmCommandKind::Resume, 0, [0.0; 3]), 5)
            .unwrap();
        assert_eq!(target(r)[..3], [300.0, 0.0, 40.0]);
        // A fault: the leg is gone; resume after it moves nothing; the state says Fault.
        m.command(&cmd(ArmCommandKind::Freeze, 0, [0.0; 3]), 6)
            .unwrap();
        m.abandon();
        assert_eq!(m.state(true).unwrap().mode, ArmMode::Fault.code());
        assert_eq!(
            m.command(&cmd(ArmCommandKind::Resume, 0, [0.0; 3]), 7),
            Ok(None)
        );
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Idle.code());
    }

    #[test]
    fn a_leg_the_controller_stops_short_or_never_starts_is_over_without_a_resend() {
        let (t, l) = trajectory();
        let mut m = Motion::new(&t, &l);
        m.feedback(at(m.configured_poses()[0], ControllerMode::Ready, 1));
        m.command(&cmd(ArmCommandKind::Run, 0, [0.0; 3]), 10)
            .unwrap();
        // At rest, not yet started: still the leg.
        assert_eq!(
            m.feedback(at(
                [300.0, 0.0, 100.0, 0.0, 0.0, 0.0],
                ControllerMode::Ready,
                20
            )),
            None
        );
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Moving.code());
        m.feedback(at(
            [300.0, 0.0, 80.0, 0.0, 0.0, 0.0],
            ControllerMode::Moving,
            30,
        ));
        // Stopped 40 mm short: over, idle (not done), and nothing is sent again.
        assert_eq!(
            m.feedback(at(
                [300.0, 0.0, 80.0, 0.0, 0.0, 0.0],
                ControllerMode::Ready,
                40
            )),
            None
        );
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Idle.code());
        // A move that never starts is given up after START_TIMEOUT_NS.
        m.command(&cmd(ArmCommandKind::Run, 0, [0.0; 3]), 50)
            .unwrap();
        m.feedback(at(
            [300.0, 0.0, 80.0, 0.0, 0.0, 0.0],
            ControllerMode::Ready,
            60 + START_TIMEOUT_NS / 2,
        ));
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Moving.code());
        m.feedback(at(
            [300.0, 0.0, 80.0, 0.0, 0.0, 0.0],
            ControllerMode::Ready,
            60 + START_TIMEOUT_NS,
        ));
        assert_eq!(m.state(false).unwrap().mode, ArmMode::Idle.code());
    }

    #[test]
    fn a_retreat_goes_up_along_the_approach_with_its_lateral_shift() {
        let (t, l) = trajectory();
        let mut m = Motion::new(&t, &l);
        m.feedback(at(
            [300.0, 0.0, 40.0, 0.0, 0.0, 0.0],
            ControllerMode::Ready,
            1,
        ));
        let r = m
            .command(&cmd(ArmCommandKind::Retreat, 0, [30.0, 2.0, -1.0]), 2)
            .unwrap();
        assert_eq!(target(r)[..3], [302.0, -1.0, 70.0]);
    }
}
