//! The message types. Each one: what it carries, who publishes it, and its layout assert.

use bytemuck::{Pod, Zeroable};
use core::mem::{align_of, size_of};
use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

use crate::{Finite, MAX_TACTELS, Sealed, Stamped, crc32c};

/// Starts every message (DESIGN §2).
///
/// A message computed from inputs carries the `origin_ns` of the input that caused it, so the
/// latency from a sensor to the actuator is `now − origin_ns` at every hop.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.Stamp.v1")]
pub struct Stamp {
    /// Per publisher, +1 for each message sent; the first message has `seq = 1`.
    pub seq: u64,
    /// CLOCK_MONOTONIC time at which the sensor data this message derives from was captured.
    pub origin_ns: u64,
    /// CLOCK_MONOTONIC time at which the message was published.
    pub publish_ns: u64,
    /// Node id of the publisher (index of the process in the graph file, see `runtime`).
    pub source: u32,
    /// Publisher instance: changes when the publishing process restarts, so that its `seq`
    /// restarting from 1 is not taken for a repeat.
    pub epoch: u32,
}
const _: () = assert!(size_of::<Stamp>() == 32 && align_of::<Stamp>() == 8);

impl Stamp {
    /// A stamp for data captured at `origin_ns`; the publishing port fills the rest.
    pub const fn captured_at(origin_ns: u64) -> Self {
        Stamp {
            seq: 0,
            origin_ns,
            publish_ns: 0,
            source: 0,
            epoch: 0,
        }
    }
}

macro_rules! stamped {
    ($($t:ty),+) => {$(
        impl Stamped for $t {
            fn stamp(&self) -> &Stamp { &self.stamp }
            fn stamp_mut(&mut self) -> &mut Stamp { &mut self.stamp }
        }
    )+};
}

macro_rules! sealed {
    ($($t:ty),+) => {$(
        impl Sealed for $t {
            fn seal(&mut self) {
                self.crc = 0;
                self.crc = crc32c(bytemuck::bytes_of(self));
            }
            fn crc_ok(&self) -> bool {
                let mut copy = *self;
                copy.crc = 0;
                crc32c(bytemuck::bytes_of(&copy)) == self.crc
            }
        }
    )+};
}

macro_rules! finite {
    ($t:ty => |$m:ident| $body:expr) => {
        impl Finite for $t {
            fn is_finite(&self) -> bool {
                let $m = self;
                $body
            }
        }
    };
}

fn all_finite(values: &[f32]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// User header of a camera frame; the payload is a `[u8]` slice of `stride × height` bytes
/// that the camera writes in place into the loaned sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.FrameHeader.v1")]
pub struct FrameHeader {
    /// `origin_ns` is the capture time of the frame.
    pub stamp: Stamp,
    /// Index of the frame at its source (device, file or simulated camera), from 0.
    pub frame_index: u64,
    /// Image width in pixels.
    pub width_px: u32,
    /// Image height in pixels.
    pub height_px: u32,
    /// Bytes from one row to the next.
    pub stride_bytes: u32,
    /// [`crate::PixelFormat`] code.
    pub pixel_format: u32,
    /// Exposure time in microseconds, 0 when unknown.
    pub exposure_us: f32,
    /// Frames the source dropped so far (device overruns, publisher without free sample).
    pub dropped: u32,
}
const _: () = assert!(size_of::<FrameHeader>() == 64 && align_of::<FrameHeader>() == 8);
finite!(FrameHeader => |m| m.exposure_us.is_finite());

/// One reading of every tactel, published by `tactile` at 100 Hz (paper 001 §IV-A).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.TactileSample.v1")]
pub struct TactileSample {
    /// `origin_ns` is the capture time of the reading.
    pub stamp: Stamp,
    /// Number of valid entries in `force_n`.
    pub n_tactels: u32,
    /// Sequence number of the sensor board's own line (serial backend), else 0.
    pub board_seq: u32,
    /// Normal force per tactel in newtons; entries past `n_tactels` are zero.
    pub force_n: [f32; MAX_TACTELS],
    /// CRC-32C, see [`Sealed`].
    pub crc: u32,
    /// Zero.
    pub reserved: u32,
}
const _: () = assert!(size_of::<TactileSample>() == 176 && align_of::<TactileSample>() == 8);
finite!(TactileSample => |m| all_finite(&m.force_n));

impl TactileSample {
    /// The valid tactel forces.
    pub fn forces(&self) -> &[f32] {
        &self.force_n[..(self.n_tactels as usize).min(MAX_TACTELS)]
    }
}

/// Paper 000's per-frame image measurements, published by `vision` for every frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.VisionIndexes.v1")]
pub struct VisionIndexes {
    /// `origin_ns` is the capture time of the frame.
    pub stamp: Stamp,
    /// `stamp.seq` of the frame these indexes come from.
    pub frame_seq: u64,
    /// IfG1 (eq. 3), IfG2 (eq. 4), IfG3 (eq. 5), IfG4 (eq. 6) of paper 000.
    pub ifg: [f32; 4],
    /// l_diff of paper 000 eq. 7, pixels.
    pub l_diff_px: f32,
    /// h_diff of paper 000 eq. 8, pixels.
    pub h_diff_px: f32,
    /// Pixels where the hand and object contours overlap (000 §III-C).
    pub overlap_px: u32,
    /// Hand region area H(t), pixels.
    pub hand_area_px: u32,
    /// Object region area O(t), pixels.
    pub object_area_px: u32,
    /// Bit 0 contact, bit 1 hand found, bit 2 object found, bit 3 transport reference set.
    pub flags: u32,
    /// Hand centroid (u, v), pixels.
    pub hand_centroid_px: [f32; 2],
    /// Object centroid (u, v), pixels.
    pub object_centroid_px: [f32; 2],
    /// Object bounding box (u, v, width, height), pixels.
    pub object_bbox_px: [f32; 4],
    /// Contour points Lucas–Kanade tracked for IfG3.
    pub tracked_points: u32,
    /// Zero.
    pub reserved: u32,
}
const _: () = assert!(size_of::<VisionIndexes>() == 120 && align_of::<VisionIndexes>() == 8);
finite!(VisionIndexes => |m| all_finite(&m.ifg)
    && all_finite(&[m.l_diff_px, m.h_diff_px])
    && all_finite(&m.hand_centroid_px)
    && all_finite(&m.object_centroid_px)
    && all_finite(&m.object_bbox_px));

impl VisionIndexes {
    /// `flags` bit: hand and object are in contact.
    pub const CONTACT: u32 = 1;
    /// `flags` bit: a hand region was found.
    pub const HAND_FOUND: u32 = 1 << 1;
    /// `flags` bit: an object region was found.
    pub const OBJECT_FOUND: u32 = 1 << 2;
    /// `flags` bit: l(0) and h(0) are latched (transport).
    pub const REFERENCED: u32 = 1 << 3;
}

/// A discrete vision finding, published by `vision` when it happens.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.VisionEvent.v1")]
pub struct VisionEvent {
    /// `origin_ns` is the capture time of the frame.
    pub stamp: Stamp,
    /// `stamp.seq` of the frame.
    pub frame_seq: u64,
    /// [`crate::VisionEventKind`] code.
    pub kind: u32,
    /// For `StopClosing` the IfG number 1–4; for `Collision` the finger (0 left, 1 right).
    pub index: u32,
    /// The value that fired.
    pub value: f32,
    /// The threshold it crossed.
    pub threshold: f32,
}
const _: () = assert!(size_of::<VisionEvent>() == 56 && align_of::<VisionEvent>() == 8);
finite!(VisionEvent => |m| m.value.is_finite() && m.threshold.is_finite());

/// Output of the tactile slip regulator (paper 001 §IV), one per tactile sample.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.SlipState.v1")]
pub struct SlipState {
    /// `origin_ns` of the tactile sample this state was computed from.
    pub stamp: Stamp,
    /// `stamp.seq` of that tactile sample.
    pub sample_seq: u64,
    /// ‖F‖∞, the off-diagonal infinity norm of the covariance (001 eqs. 7–8).
    pub f_inf: f32,
    /// β(t_k) = ‖F‖∞ when ‖F‖∞ > H, else 0 (001 §IV-F); the 0/1 slip signal of Fig. 7 is the
    /// `SLIP` flag.
    pub beta: f32,
    /// Σβ since the lift began (001 eq. 9).
    pub beta_sum: f32,
    /// F_des, the desired force the grasp started with, newtons.
    pub desired_n: f32,
    /// F_G = F_des + α Σβ (001 eq. 9), clamped to the crush guard, newtons.
    pub setpoint_n: f32,
    /// Bit 0 calibrated, bit 1 probing, bit 2 slip, bit 3 clamped by the crush guard.
    pub flags: u32,
    /// CRC-32C, see [`Sealed`].
    pub crc: u32,
    /// Zero.
    pub reserved: u32,
}
const _: () = assert!(size_of::<SlipState>() == 72 && align_of::<SlipState>() == 8);
finite!(SlipState => |m| all_finite(&[m.f_inf, m.beta, m.beta_sum, m.desired_n, m.setpoint_n]));

impl SlipState {
    /// `flags` bit: d_max is calibrated (001 eq. 3).
    pub const CALIBRATED: u32 = 1;
    /// `flags` bit: the probing phase is running.
    pub const PROBING: u32 = 1 << 1;
    /// `flags` bit: β = 1 for this sample.
    pub const SLIP: u32 = 1 << 2;
    /// `flags` bit: F_G was clamped to the crush guard.
    pub const CLAMPED: u32 = 1 << 3;
    /// `flags` bit: the lift is on (eq. 9 integrates); before it `setpoint_n` is only the
    /// configured F_des, not a grip anyone asked for.
    pub const LIFTING: u32 = 1 << 4;
}

/// A command to the hand, published by `grasp` only (one publisher admitted).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.GripCommand.v1")]
pub struct GripCommand {
    /// `origin_ns` of the input this command answers.
    pub stamp: Stamp,
    /// [`crate::GripMode`] code.
    pub mode: u32,
    /// [`crate::CommandCause`] code.
    pub cause: u32,
    /// Grip force (Force) or force limit (Close), newtons.
    pub force_n: f32,
    /// Target finger closure for Open, radians of the proximal joint.
    pub position_rad: f32,
    /// Closing speed for Close, radians per second.
    pub speed_rad_s: f32,
    /// CRC-32C, see [`Sealed`].
    pub crc: u32,
}
const _: () = assert!(size_of::<GripCommand>() == 56 && align_of::<GripCommand>() == 8);
finite!(GripCommand => |m| all_finite(&[m.force_n, m.position_rad, m.speed_rad_s]));

/// What the actuator applied, published by `actuator` after every servo cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.ActuatorState.v1")]
pub struct ActuatorState {
    /// `origin_ns` of the command it applied last (the cause stamp).
    pub stamp: Stamp,
    /// `stamp.seq` of that command.
    pub command_seq: u64,
    /// CLOCK_MONOTONIC time the command reached the servo.
    pub applied_ns: u64,
    /// Proximal joint position, radians.
    pub position_rad: f32,
    /// Proximal joint velocity, radians per second.
    pub velocity_rad_s: f32,
    /// Grip force estimated from the servo current, newtons.
    pub force_n: f32,
    /// Servo current, milliamperes.
    pub current_ma: f32,
    /// [`crate::GripMode`] code in force.
    pub mode: u32,
    /// [`crate::SafetyState`] code.
    pub safety: u32,
    /// Commands rejected by the safety layer so far.
    pub rejected: u32,
    /// Servo Hardware Error Status bits (Dynamixel), 0 when none.
    pub hw_error: u32,
    /// CRC-32C, see [`Sealed`].
    pub crc: u32,
    /// Zero.
    pub reserved: u32,
}
const _: () = assert!(size_of::<ActuatorState>() == 88 && align_of::<ActuatorState>() == 8);
finite!(ActuatorState => |m| all_finite(&[m.position_rad, m.velocity_rad_s, m.force_n, m.current_ma]));

/// A command to the arm, published by `grasp` only (one publisher admitted).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.ArmCommand.v1")]
pub struct ArmCommand {
    /// `origin_ns` of the input this command answers.
    pub stamp: Stamp,
    /// [`crate::ArmCommandKind`] code.
    pub kind: u32,
    /// Trajectory segment (Run).
    pub segment: u32,
    /// Target pose x, y, z (mm), roll, pitch, yaw (rad).
    pub target: [f32; 6],
    /// Cartesian speed, millimetres per second.
    pub speed_mm_s: f32,
    /// CRC-32C, see [`Sealed`].
    pub crc: u32,
}
const _: () = assert!(size_of::<ArmCommand>() == 72 && align_of::<ArmCommand>() == 8);
finite!(ArmCommand => |m| all_finite(&m.target) && m.speed_mm_s.is_finite());

/// Where the arm is, published by `arm` every cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.ArmState.v1")]
pub struct ArmState {
    /// `origin_ns` is the time the pose was read.
    pub stamp: Stamp,
    /// Tool pose x, y, z (mm), roll, pitch, yaw (rad).
    pub pose: [f32; 6],
    /// Tool velocity, millimetres per second.
    pub velocity_mm_s: [f32; 3],
    /// Tool acceleration, millimetres per second squared.
    pub accel_mm_s2: [f32; 3],
    /// Trajectory segment being executed.
    pub segment: u32,
    /// Progress along the segment, 0–1.
    pub progress: f32,
    /// [`crate::ArmMode`] code.
    pub mode: u32,
    /// CRC-32C, see [`Sealed`].
    pub crc: u32,
}
const _: () = assert!(size_of::<ArmState>() == 96 && align_of::<ArmState>() == 8);
finite!(ArmState => |m| all_finite(&m.pose) && all_finite(&m.velocity_mm_s)
    && all_finite(&m.accel_mm_s2) && m.progress.is_finite());

/// A transition of the grasp phase machine, published by `grasp`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.PhaseEvent.v1")]
pub struct PhaseEvent {
    /// `origin_ns` of the input that caused the transition.
    pub stamp: Stamp,
    /// [`crate::Phase`] code left.
    pub from: u32,
    /// [`crate::Phase`] code entered.
    pub to: u32,
    /// For `Grasp → Probe/Transport` the IfG that stopped the closing (1–4), else 0.
    pub reason: u32,
    /// Pick-and-place attempt, from 1; corrections of paper 002 count up within one pick.
    pub attempt: u32,
    /// Grip force commanded at the transition, newtons.
    pub grip_n: f32,
    /// Zero.
    pub reserved: u32,
}
const _: () = assert!(size_of::<PhaseEvent>() == 56 && align_of::<PhaseEvent>() == 8);
finite!(PhaseEvent => |m| m.grip_n.is_finite());

/// One decision of the grasp's grip-force policy (`grasp/decision`): which channel's evidence
/// moved the grip, from what to what, and the force window it had to stay in. The supervisor
/// writes every one into `events.jsonl`.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.GripDecision.v1")]
pub struct GripDecision {
    /// `origin_ns` of the evidence (tactile sample, frame, actuator state) decided on.
    pub stamp: Stamp,
    /// Pick-and-place attempt, as in [`PhaseEvent::attempt`].
    pub attempt: u32,
    /// [`crate::DecisionKind`] code.
    pub kind: u32,
    /// [`crate::DecisionChannel`] code.
    pub channel: u32,
    /// The evidence: β (tactile), l_diff or h_diff (vision), the force at which closing
    /// stopped (window).
    pub evidence: f32,
    /// What the evidence is measured against: H (tactile), the event's threshold (vision).
    pub threshold: f32,
    /// Grip before the decision, newtons per finger.
    pub from_n: f32,
    /// Grip after it, newtons per finger.
    pub to_n: f32,
    /// The window's floor: the least grip the slip evidence says is needed, newtons.
    pub floor_n: f32,
    /// The window's ceiling: the most the closing says the object takes, newtons.
    pub ceiling_n: f32,
    /// Contact stiffness the closing measured, newtons per radian of servo travel.
    pub stiffness_n_rad: f32,
}
const _: () = assert!(size_of::<GripDecision>() == 72 && align_of::<GripDecision>() == 8);
finite!(GripDecision => |m| all_finite(&[m.evidence, m.threshold, m.from_n, m.to_n, m.floor_n,
    m.ceiling_n, m.stiffness_n_rad]));

/// Liveness from inside a process's loop, published at a few hertz by every process.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.Heartbeat.v1")]
pub struct Heartbeat {
    /// `origin_ns` is the time of the loop iteration that sent it.
    pub stamp: Stamp,
    /// Iterations of the process's loop so far; a hung loop stops counting.
    pub loop_count: u64,
    /// OS process id.
    pub pid: u32,
    /// [`crate::ProcessState`] code.
    pub state: u32,
}
const _: () = assert!(size_of::<Heartbeat>() == 48 && align_of::<Heartbeat>() == 8);

/// Counters and timings of a process, published about once a second.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.Health.v2")]
pub struct Health {
    /// `origin_ns` is the time the report was made.
    pub stamp: Stamp,
    /// Loop iterations so far.
    pub loop_count: u64,
    /// Steps that completed after `release + deadline`.
    pub deadline_misses: u64,
    /// Largest release lateness seen, nanoseconds.
    pub lateness_max_ns: u64,
    /// 99th percentile of release lateness, nanoseconds.
    pub lateness_p99_ns: u64,
    /// Rejected inputs per [`crate::RejectReason`] code (index = code).
    pub rejected: [u32; crate::RejectReason::COUNT],
    /// Sequence gaps seen on inputs (messages lost upstream; counted, not rejected).
    pub seq_gaps: u32,
    /// Process-specific stage timings of the last step, nanoseconds (vision: HSV, threshold,
    /// contours, flow, indexes; others leave zeros).
    pub stage_ns: [u32; 8],
    /// CPU the loop thread is pinned to, −1 when not pinned.
    pub cpu: i32,
    /// SCHED_FIFO priority granted, 0 when running SCHED_OTHER.
    pub rt_priority: i32,
    /// Bit 0 memory locked (mlockall granted).
    pub rt_flags: u32,
    /// Lines of its event log that could not be written (a full disk) so far: the supervisor's
    /// own report; 0 from every other process.
    pub log_dropped: u32,
}
const _: () = assert!(size_of::<Health>() == 152 && align_of::<Health>() == 8);

/// A latency budget or deadline broken, published by the supervisor.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.BudgetViolation.v1")]
pub struct BudgetViolation {
    /// `origin_ns` of the message whose latency broke the budget.
    pub stamp: Stamp,
    /// Index of the chain (or process, for deadlines and liveness) in the graph file.
    pub subject: u32,
    /// [`crate::ViolationKind`] code.
    pub kind: u32,
    /// Measured latency, nanoseconds.
    pub latency_ns: u64,
    /// Budget it broke, nanoseconds.
    pub budget_ns: u64,
    /// `stamp.seq` of the late message.
    pub cause_seq: u64,
}
const _: () = assert!(size_of::<BudgetViolation>() == 64 && align_of::<BudgetViolation>() == 8);

/// A safe-state order of the supervisor (DESIGN §5), on the command service `supervisor/order`
/// (one publisher admitted). The actuator and the arm listen to it; their own watchdogs protect
/// whether or not orders arrive.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.SafetyOrder.v1")]
pub struct SafetyOrder {
    /// `origin_ns` is the time the fault that caused the order was detected.
    pub stamp: Stamp,
    /// [`crate::SafetyOrderKind`] code.
    pub order: u32,
    /// Node id (index in the graph file) of the process whose fault caused the order;
    /// `u32::MAX` when no process did (a chain budget, an operator, shutdown).
    pub cause_process: u32,
    /// [`crate::SafetyReason`] code.
    pub reason: u32,
    /// CRC-32C, see [`Sealed`].
    pub crc: u32,
}
const _: () = assert!(size_of::<SafetyOrder>() == 48 && align_of::<SafetyOrder>() == 8);

impl SafetyOrder {
    /// `cause_process` when no process caused the order.
    pub const NO_PROCESS: u32 = u32::MAX;
}

/// A command of `deftgrip ctl` to the supervisor, on the request-response service
/// [`crate::service::CTL`]. The supervisor answers every one with a [`CtlReply`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.CtlRequest.v1")]
pub struct CtlRequest {
    /// [`crate::CtlCommand`] code.
    pub command: u32,
    /// 1 when the operator confirmed (`release-power --confirm`).
    pub confirm: u32,
    /// Chosen by the client, echoed in the reply.
    pub id: u64,
}
const _: () = assert!(size_of::<CtlRequest>() == 16 && align_of::<CtlRequest>() == 8);

/// The supervisor's answer to a [`CtlRequest`].
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.CtlReply.v1")]
pub struct CtlReply {
    /// The request's `id`.
    pub id: u64,
    /// 1 accepted, 0 refused.
    pub accepted: u32,
    /// Bytes of `text` used.
    pub len: u32,
    /// What was done, or why not, UTF-8.
    pub text: [u8; CtlReply::TEXT],
}
const _: () = assert!(size_of::<CtlReply>() == 16 + CtlReply::TEXT);

impl CtlReply {
    /// Room for the text, bytes.
    pub const TEXT: usize = 1024;

    /// A reply to request `id`; the text is cut at a character boundary when it is too long.
    pub fn new(id: u64, accepted: bool, text: &str) -> Self {
        let mut r = CtlReply::zeroed();
        r.id = id;
        r.accepted = u32::from(accepted);
        let mut n = text.len().min(Self::TEXT);
        while !text.is_char_boundary(n) {
            n -= 1;
        }
        r.text[..n].copy_from_slice(&text.as_bytes()[..n]);
        r.len = n as u32;
        r
    }

    /// The text.
    pub fn text(&self) -> &str {
        let n = (self.len as usize).min(Self::TEXT);
        core::str::from_utf8(&self.text[..n]).unwrap_or("(reply text is not UTF-8)")
    }
}

/// Ground truth of the simulated cell, published by `world`. Tests and trials judge by it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.WorldTruth.v1")]
pub struct WorldTruth {
    /// `origin_ns` is the simulated time of this state.
    pub stamp: Stamp,
    /// Bits: 0 left contact, 1 right contact, 2 held, 3 damaged, 4 crushed, 5 dropped.
    pub flags: u32,
    /// Index of the object in the world's object library.
    pub object_id: u32,
    /// Normal force per finger (left, right), newtons.
    pub force_n: [f32; 2],
    /// Peak total grip force so far, newtons.
    pub peak_force_n: f32,
    /// Slip of the object relative to the fingers so far, millimetres.
    pub slip_mm: f32,
    /// Present slip speed, millimetres per second.
    pub slip_speed_mm_s: f32,
    /// Rotation of the object relative to the fingers, radians.
    pub rotation_rad: f32,
    /// Damage as a fraction of the object's limit (≥ 1 is damaged).
    pub damage: f32,
    /// Object pose x, y, z (mm), roll, pitch, yaw (rad).
    pub object_pose: [f32; 6],
    /// Joint angles: left proximal, left distal, right proximal, right distal, radians.
    pub joints_rad: [f32; 4],
    /// Zero.
    pub reserved: u32,
}
const _: () = assert!(size_of::<WorldTruth>() == 112 && align_of::<WorldTruth>() == 8);
finite!(WorldTruth => |m| all_finite(&m.force_n)
    && all_finite(&[m.peak_force_n, m.slip_mm, m.slip_speed_mm_s, m.rotation_rad, m.damage])
    && all_finite(&m.object_pose) && all_finite(&m.joints_rad));

impl WorldTruth {
    /// `flags` bit: left finger touches the object.
    pub const CONTACT_LEFT: u32 = 1;
    /// `flags` bit: right finger touches the object.
    pub const CONTACT_RIGHT: u32 = 1 << 1;
    /// `flags` bit: the object is held off the table by the fingers.
    pub const HELD: u32 = 1 << 2;
    /// `flags` bit: damage reached the object's limit (soft strain or brittle force).
    pub const DAMAGED: u32 = 1 << 3;
    /// `flags` bit: a brittle object broke.
    pub const CRUSHED: u32 = 1 << 4;
    /// `flags` bit: the object fell out of the hand.
    pub const DROPPED: u32 = 1 << 5;
}

/// What the simulated camera sees, published by `world` (at most 1 kHz); the sim camera renders
/// it with `world::render`. Geometry is in the world frame in millimetres: x right, z up, y away
/// from the camera (depth); the camera looks along +y, so image u grows with x and v with −z.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("deftgrip.SceneState.v1")]
pub struct SceneState {
    /// `origin_ns` is the simulated time of this state.
    pub stamp: Stamp,
    /// Index of the object in the world's object library.
    pub object_id: u32,
    /// Bits: 0 held, 1 damaged, 2 crushed, 3 dropped, 4 wet fingers, 5 camera moving.
    pub flags: u32,
    /// Outline of the object as seen by the camera (world's `Shape` code).
    pub shape: u32,
    /// Surface texture (world's `Texture` code).
    pub texture: u32,
    /// Object colour blue, green, red, and texture contrast (0–255).
    pub object_bgr: [u8; 4],
    /// Object centre x, y, z (mm), roll, pitch, yaw (rad); pitch turns it in the image plane.
    pub object_pose: [f32; 6],
    /// Present (deformed) extent along x, y, z, millimetres.
    pub object_size_mm: [f32; 3],
    /// Undeformed extent along x, y, z, millimetres.
    pub rest_size_mm: [f32; 3],
    /// How far a squeezed soft object swells over each finger pad, millimetres (IfG4).
    pub bulge_mm: f32,
    /// Finger links in the image plane (x, z mm): left base, joint, tip; right base, joint, tip.
    pub fingers_mm: [f32; 12],
    /// Thickness of a finger link, millimetres.
    pub finger_width_mm: f32,
    /// Palm rectangle x0, z0, x1, z1, millimetres.
    pub palm_mm: [f32; 4],
    /// Height of the table top, millimetres.
    pub table_z_mm: f32,
    /// Camera: image-centre x, z (mm), millimetres per pixel at the object plane for a
    /// 640-pixel-wide image, roll (rad).
    pub camera: [f32; 4],
    /// Lighting gain (1 = nominal).
    pub light_gain: f32,
    /// Sensor noise, standard deviation in grey levels.
    pub noise_sigma: f32,
    /// Seed of this frame's sensor noise.
    pub frame_seed: u32,
    /// Seed of the object's texture (fixed per object, so texture moves with the object).
    pub texture_seed: u32,
    /// Damage as a fraction of the object's limit (≥ 1 is damaged).
    pub damage: f32,
    /// Zero.
    pub reserved: u32,
}
const _: () = assert!(size_of::<SceneState>() == 216 && align_of::<SceneState>() == 8);
finite!(SceneState => |m| all_finite(&m.object_pose) && all_finite(&m.object_size_mm)
    && all_finite(&m.rest_size_mm) && all_finite(&m.fingers_mm) && all_finite(&m.palm_mm)
    && all_finite(&m.camera)
    && all_finite(&[m.bulge_mm, m.finger_width_mm, m.table_z_mm, m.light_gain, m.noise_sigma, m.damage]));

impl SceneState {
    /// `flags` bit: the object is held off the table.
    pub const HELD: u32 = 1;
    /// `flags` bit: the object is damaged.
    pub const DAMAGED: u32 = 1 << 1;
    /// `flags` bit: a brittle object broke.
    pub const CRUSHED: u32 = 1 << 2;
    /// `flags` bit: the object fell.
    pub const DROPPED: u32 = 1 << 3;
    /// `flags` bit: the fingers are wet.
    pub const WET: u32 = 1 << 4;
    /// `flags` bit: the camera moves (head camera of paper 002).
    pub const CAMERA_MOVING: u32 = 1 << 5;
}

stamped!(
    FrameHeader,
    TactileSample,
    VisionIndexes,
    VisionEvent,
    SlipState,
    GripCommand,
    ActuatorState,
    ArmCommand,
    ArmState,
    PhaseEvent,
    GripDecision,
    Heartbeat,
    Health,
    BudgetViolation,
    SafetyOrder,
    WorldTruth,
    SceneState
);
sealed!(
    TactileSample,
    SlipState,
    GripCommand,
    ActuatorState,
    ArmCommand,
    ArmState,
    SafetyOrder
);

macro_rules! always_finite {
    ($($t:ty),+) => {$(
        impl Finite for $t {
            fn is_finite(&self) -> bool { true }
        }
    )+};
}
always_finite!(Heartbeat, Health, BudgetViolation, SafetyOrder);

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> TactileSample {
        let mut s = TactileSample::zeroed();
        s.stamp = Stamp {
            seq: 7,
            origin_ns: 1_000,
            publish_ns: 1_500,
            source: 2,
            epoch: 9,
        };
        s.n_tactels = 2;
        s.force_n[0] = 1.25;
        s.force_n[1] = 0.75;
        s
    }

    #[test]
    fn seal_then_check_accepts_and_any_flipped_bit_is_caught() {
        let mut s = sample();
        s.seal();
        assert!(s.crc_ok());
        let bytes = bytemuck::bytes_of(&s).to_vec();
        for byte in 0..bytes.len() {
            let mut corrupt = bytes.clone();
            corrupt[byte] ^= 0x10;
            let c: TactileSample = bytemuck::pod_read_unaligned(&corrupt);
            assert!(!c.crc_ok(), "flipped bit in byte {byte} not detected");
        }
    }

    #[test]
    fn crc32c_matches_the_standard_check_value() {
        // CRC-32C check value for "123456789" (RFC 3720 B.4).
        assert_eq!(crc32c(b"123456789"), 0xE306_9283);
    }

    #[test]
    fn nan_anywhere_in_the_forces_is_not_finite() {
        let mut s = sample();
        assert!(s.is_finite());
        s.force_n[31] = f32::NAN;
        assert!(!s.is_finite());
        s.force_n[31] = f32::INFINITY;
        assert!(!s.is_finite());
    }

    #[test]
    fn forces_returns_only_the_valid_tactels() {
        assert_eq!(sample().forces(), &[1.25, 0.75]);
        let mut s = sample();
        s.n_tactels = 1000;
        assert_eq!(s.forces().len(), MAX_TACTELS);
    }
}
