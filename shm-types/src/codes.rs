//! Integer codes for every enumeration that crosses shared memory.
//!
//! A Rust enum with an invalid discriminant is undefined behaviour, so shared memory carries a
//! `u32` and readers convert it with `TryFrom<u32>`, which rejects unknown codes.

use core::fmt;

/// A `u32` read from shared memory that names no variant of the enum it should encode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UnknownCode {
    /// The enum the code was read as.
    pub enum_name: &'static str,
    /// The code that was read.
    pub code: u32,
}

impl fmt::Display for UnknownCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} has no variant with code {}",
            self.enum_name, self.code
        )
    }
}

impl core::error::Error for UnknownCode {}

macro_rules! code_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $( $(#[$vmeta:meta])* $variant:ident = $code:literal ),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $( $(#[$vmeta])* $variant = $code ),+
        }

        impl $name {
            /// Every variant, in code order.
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            /// The code this variant crosses shared memory as.
            pub const fn code(self) -> u32 {
                self as u32
            }

            /// The variant's name, as used in logs and reports.
            pub const fn name(self) -> &'static str {
                match self {
                    $($name::$variant => stringify!($variant)),+
                }
            }
        }

        impl TryFrom<u32> for $name {
            type Error = UnknownCode;

            fn try_from(code: u32) -> Result<Self, UnknownCode> {
                match code {
                    $($code => Ok($name::$variant),)+
                    _ => Err(UnknownCode { enum_name: stringify!($name), code }),
                }
            }
        }

        impl From<$name> for u32 {
            fn from(value: $name) -> u32 {
                value.code()
            }
        }

        impl core::fmt::Display for $name {
            fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

code_enum! {
    /// Pixel layout of a camera frame.
    pub enum PixelFormat {
        /// 3 bytes per pixel, blue first (OpenCV's native order).
        Bgr8 = 1,
        /// 3 bytes per pixel, red first.
        Rgb8 = 2,
        /// 1 byte per pixel.
        Mono8 = 3,
    }
}

impl PixelFormat {
    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> u32 {
        match self {
            PixelFormat::Bgr8 | PixelFormat::Rgb8 => 3,
            PixelFormat::Mono8 => 1,
        }
    }
}

code_enum! {
    /// What a [`crate::VisionEvent`] reports (paper 000 §III, paper 002).
    pub enum VisionEventKind {
        /// Hand and object contours overlap by at least the contact threshold (000 §III-C).
        Contact = 1,
        /// An Index for Grasping says: stop closing (000 §III-D); `index` names which.
        StopClosing = 2,
        /// l_diff exceeded its threshold during transport (000 eq. 7).
        Slip = 3,
        /// h_diff exceeded its threshold during transport (000 eq. 8).
        Rotation = 4,
        /// A premature collision during the approach (002 §III); `index` names the finger.
        Collision = 5,
    }
}

code_enum! {
    /// Mode of a [`crate::GripCommand`] and of the grip an actuator applies.
    pub enum GripMode {
        /// Close at `speed_rad_s` until told otherwise, current limited to `force_n`.
        Close = 1,
        /// Hold the present closure and regulate the grip force to `force_n`.
        Force = 2,
        /// Keep the last valid grip (safe state HOLD, DESIGN §5).
        Hold = 3,
        /// Open to `position_rad` (only allowed when no object is held above the table).
        Open = 4,
        /// Torque off (safe state RELEASE-POWER): only when finger position is unknown or an
        /// operator asks.
        ReleasePower = 5,
        /// Stop moving and keep the present position.
        Stop = 6,
    }
}

code_enum! {
    /// Why a [`crate::GripCommand`] was sent.
    pub enum CommandCause {
        /// Part of the phase machine's plan (close, open, …).
        Phase = 1,
        /// The tactile slip regulator raised the setpoint (001 eq. 9).
        TactileSlip = 2,
        /// A vision slip or rotation event tightened the grip (000 §III-E).
        VisionSlip = 3,
        /// A safe state ordered by the supervisor or a watchdog.
        Safety = 4,
        /// An operator.
        Operator = 5,
    }
}

code_enum! {
    /// What a [`crate::GripDecision`] decided.
    pub enum DecisionKind {
        /// The closing set the grasp's force window (floor and ceiling).
        Window = 1,
        /// Slip evidence raised the grip.
        Raise = 2,
        /// Slip evidence asked for more than the ceiling: the grip went to the ceiling.
        Clamped = 3,
        /// The floor crossed the ceiling: the object is put back rather than crushed.
        Unholdable = 4,
        /// Evidence of a slip already being answered: the raise in progress covers it.
        Fused = 5,
    }
}

code_enum! {
    /// Which sensing channel a [`crate::GripDecision`] acted on.
    pub enum DecisionChannel {
        /// The closing itself (force and servo travel after contact).
        Closing = 1,
        /// The tactile slip regulator's β (001 §IV-F).
        Tactile = 2,
        /// A vision slip (l_diff) or rotation (h_diff) event (000 §III-E).
        Vision = 3,
        /// The path ahead: the margin for its accelerations once the lift-off holds.
        Path = 4,
    }
}

code_enum! {
    /// Safety state of the actuator (DESIGN §5).
    pub enum SafetyState {
        /// Commands are applied.
        Normal = 1,
        /// HOLD: last valid grip kept, clamped between hold floor and crush guard.
        Hold = 2,
        /// RELEASE-POWER: torque off.
        ReleasePower = 3,
    }
}

code_enum! {
    /// What an [`crate::ArmCommand`] asks.
    pub enum ArmCommandKind {
        /// Run the configured trajectory from segment `segment`.
        Run = 1,
        /// Stop at once and hold the pose (safe state).
        Freeze = 2,
        /// Continue after a freeze.
        Resume = 3,
        /// Move to `target` at `speed_mm_s`.
        MoveTo = 4,
        /// Move straight back along the approach by `target[0]` mm (002 §IV-B).
        Retreat = 5,
    }
}

code_enum! {
    /// Motion state of the arm.
    pub enum ArmMode {
        /// At rest, waiting for a command.
        Idle = 1,
        /// Executing a motion.
        Moving = 2,
        /// Frozen by command.
        Frozen = 3,
        /// The last motion finished.
        Done = 4,
        /// The arm's controller is lost or reports an error or a protective stop: nothing
        /// moves until it clears and a new command comes.
        Fault = 5,
    }
}

code_enum! {
    /// Phases of one pick-and-place (DESIGN §3, paper 000 Fig. 1).
    pub enum Phase {
        /// Waiting for a start.
        Idle = 1,
        /// Arm moves toward the grasp pose; vision watches for collisions (002).
        Approach = 2,
        /// Hand closes at constant speed until contact (000 §III-C).
        Close = 3,
        /// After contact, closing continues until an IfG stops it (000 §III-D).
        Grasp = 4,
        /// Hold still while the slip regulator calibrates (001 §IV-G).
        Probe = 5,
        /// Arm carries the object along P0→P1→… (000 Fig. 13).
        Transport = 6,
        /// Lower and open.
        Place = 7,
        /// Hand open, object released.
        Release = 8,
        /// Retreat after a premature collision (002 §IV-B).
        Correct = 9,
        /// The grasp was given up.
        Failed = 10,
        /// Safe state HOLD in force.
        SafeHold = 11,
    }
}

code_enum! {
    /// Life-cycle state a process reports in its [`crate::Heartbeat`].
    pub enum ProcessState {
        /// Opening ports, calibrating.
        Starting = 1,
        /// Running normally.
        Running = 2,
        /// Running without an input it would normally use.
        Degraded = 3,
        /// Shutting down.
        Stopping = 4,
        /// Running, but the device it drives is lost or reports a fault (a lost connection, a
        /// controller error, a protective stop): the supervisor treats it as a fault.
        Faulted = 5,
    }
}

code_enum! {
    /// Why an input was rejected (index into [`crate::Health::rejected`]).
    pub enum RejectReason {
        /// Older than the input's `max_age`.
        Stale = 0,
        /// A sequence number not greater than the last one accepted.
        Repeat = 1,
        /// A NaN or infinite field.
        NonFinite = 2,
        /// CRC mismatch.
        Crc = 3,
        /// A value outside its documented range.
        Range = 4,
        /// An enum code that names no variant.
        BadCode = 5,
        /// An `origin_ns` later than the receiver's clock (plus a small tolerance): every
        /// process of a graph stamps from the same `CLOCK_MONOTONIC`, so a stamp from the
        /// future is forged or corrupt, and would never turn stale.
        Future = 6,
        /// A sequence number more than the input's bound ahead of the last one accepted from
        /// its publisher: accepting it would lock the real publisher out (every later seq
        /// would look repeated).
        Jump = 7,
        /// Published by a process that is not the graph's producer of the topic (a stranger on
        /// the service, a stale process of an earlier run, a stamp naming another publisher).
        Foreign = 8,
    }
}

impl RejectReason {
    /// How many reasons there are (the length of [`crate::Health::rejected`]).
    pub const COUNT: usize = 9;
}
const _: () = assert!(RejectReason::ALL.len() == RejectReason::COUNT);

code_enum! {
    /// What a [`crate::BudgetViolation`] is about.
    pub enum ViolationKind {
        /// An end-to-end chain exceeded its budget.
        Chain = 1,
        /// One hop exceeded its budget.
        Hop = 2,
        /// A process step completed after its deadline (release lateness included).
        Deadline = 3,
        /// A process stopped sending heartbeats.
        Liveness = 4,
        /// A re-published state (sent every cycle, a held grip) was derived from an input
        /// older than that input's `state_age`; `subject` is the hop's index.
        StateAge = 5,
    }
}

code_enum! {
    /// What a [`crate::SafetyOrder`] orders (DESIGN §5).
    pub enum SafetyOrderKind {
        /// HOLD: keep the last valid grip, clamped between the object's hold floor and crush
        /// guard.
        Hold = 1,
        /// Stop the arm at once and hold its pose.
        FreezeArm = 2,
        /// The fault is over: leave HOLD / the freeze and follow commands again.
        Resume = 3,
        /// RELEASE-POWER: torque off (finger position unknown, or an operator asks).
        ReleasePower = 4,
        /// The operator's `place`: finish the pick in progress by placing what is held, then
        /// start no new one until a `Resume` with reason `Operator`. For the grasp only.
        PlaceAndWait = 5,
        /// The operator's `stop`: finish the pick in progress by placing what is held, then
        /// end the job. For the grasp only.
        PlaceAndEnd = 6,
    }
}

code_enum! {
    /// What `deftgrip ctl` asks of the supervisor ([`crate::CtlRequest`]).
    pub enum CtlCommand {
        /// The supervisor's view: processes, safe state and its causes, operator holds.
        Status = 1,
        /// HOLD at the current grip and freeze the arm, until `Resume`.
        Pause = 2,
        /// Leave the operator's pause, or the grasp's SafeHold once the fault that caused it
        /// is over; refused, with the causes, while a fault's safe state is in force.
        Resume = 3,
        /// Finish the pick in progress by placing what is held, then wait.
        Place = 4,
        /// Finish the pick in progress by placing what is held, then end the job.
        Stop = 5,
        /// Torque off the hand. Needs `confirm`.
        ReleasePower = 6,
    }
}

code_enum! {
    /// Why the supervisor sent a [`crate::SafetyOrder`].
    pub enum SafetyReason {
        /// A process exited or was killed.
        ProcessDied = 1,
        /// A process is alive but its loop stopped (heartbeats or loop count).
        ProcessHung = 2,
        /// A process's heartbeats paused longer than allowed, short of a hang.
        ProcessStalled = 3,
        /// A chain with `on_miss = "safe_state"` broke its budget.
        BudgetMissed = 4,
        /// An operator asked.
        Operator = 5,
        /// Every fault that caused the safe state is over.
        Recovered = 6,
        /// The supervisor is shutting the graph down.
        Shutdown = 7,
        /// A process reports that the device it drives faulted ([`crate::ProcessState::Faulted`]).
        DeviceFault = 8,
    }
}
