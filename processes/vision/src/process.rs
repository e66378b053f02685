//! The vision process as a graph process ([`runtime::contract::Process`]): released by each
//! `camera/frame` (the newest, never a backlog), it reads `grasp/phase` and
//! `grasp/grip_command` first, then runs paper 000's indexes on the frame and sends
//! `vision/indexes` and its `vision/event`s; paper 002's collision watch runs after the
//! indexes are sent, so it never delays them.

use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use runtime::contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use runtime::{Flow, Invalid, ProcessSpec};
use shm_types::{
    CommandCause, GripCommand, Phase, PhaseEvent, ProcessState, RejectReason, service,
};

use crate::approach::ApproachWatch;
use crate::{Vision, VisionError, VisionParams, stage};

/// Slot of `Health::stage_ns` that carries the age of the frame when its step started.
pub const FRAME_AGE_SLOT: usize = stage::COUNT;

/// The `vision` process.
pub struct VisionProcess {
    vision: Vision,
    watch: Option<ApproachWatch>,
    params: VisionParams,
    phase: Phase,
    packed: Vec<u8>,
    overlay: Mat,
    warned_mismatch: bool,
    late: bool,
    stage_ns: [u32; 8],
}

impl std::fmt::Debug for VisionProcess {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VisionProcess")
            .field("phase", &self.phase)
            .finish_non_exhaustive()
    }
}

fn failed(e: impl std::fmt::Display) -> StepError {
    StepError::Process(e.to_string())
}

impl VisionProcess {
    /// The pipeline (its measurements, its masks).
    pub fn vision(&self) -> &Vision {
        &self.vision
    }

    /// The phase vision last heard of.
    pub fn phase(&self) -> Phase {
        self.phase
    }
}

impl Process for VisionProcess {
    const KIND: &'static str = "vision";
    type Params = VisionParams;
    const PORTS: Ports = Ports {
        inputs: &[
            InPort::optional(service::PHASE),
            InPort::optional(service::GRIP_COMMAND),
            InPort::required(service::CAMERA_FRAME),
        ],
        outputs: &[service::VISION_INDEXES, service::VISION_EVENT],
    };

    fn new(params: &VisionParams, _entry: &ProcessSpec) -> Result<Self, Invalid> {
        let located = |e: VisionError| match e {
            VisionError::Param { key, message } => Invalid::new(key, message),
            other => Invalid::new("", other.to_string()),
        };
        let vision = Vision::new(params).map_err(located)?;
        let watch = if params.collision_every > 0 {
            Some(
                ApproachWatch::new(&params.collision_params(), params.collision_every, &vision)
                    .map_err(located)?,
            )
        } else {
            None
        };
        if let Some(dir) = &params.overlay_dir {
            std::fs::create_dir_all(dir).map_err(|e| {
                Invalid::new(
                    "overlay_dir",
                    format!("cannot create {}: {e}", dir.display()),
                )
            })?;
        }
        Ok(VisionProcess {
            vision,
            watch,
            params: params.clone(),
            phase: Phase::Idle,
            packed: Vec::new(),
            overlay: Mat::default(),
            warned_mismatch: false,
            late: false,
            stage_ns: [0; 8],
        })
    }

    fn release_deadline(&self, entry: &ProcessSpec) -> Option<std::time::Duration> {
        Some(
            entry
                .deadline
                .unwrap_or(std::time::Duration::from_millis(500)),
        )
    }

    fn step(
        &mut self,
        wake: Wake,
        now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<Flow, StepError> {
        self.late = wake == Wake::Late;
        while let Some(ev) = inbox.next::<PhaseEvent>(service::PHASE)? {
            match Phase::try_from(ev.to) {
                Ok(to) => self.phase = to,
                Err(_) => inbox.reject(service::PHASE, RejectReason::BadCode),
            }
        }
        while let Some(cmd) = inbox.next::<GripCommand>(service::GRIP_COMMAND)? {
            let settle = self.vision.params().rereference_settle_ms > 0;
            if cmd.cause == CommandCause::VisionSlip.code() && !settle {
                self.vision.tightened();
            } else if settle
                && (cmd.cause == CommandCause::VisionSlip.code()
                    || cmd.cause == CommandCause::TactileSlip.code())
            {
                self.vision.tightened_at(cmd.stamp.origin_ns);
            }
        }
        let Some(frame) = inbox.frame(service::CAMERA_FRAME)? else {
            return Ok(Flow::Continue);
        };
        let header = frame.header;
        self.stage_ns[FRAME_AGE_SLOT] =
            u32::try_from(now_ns.saturating_sub(header.stamp.origin_ns)).unwrap_or(u32::MAX);
        if let Err(m) = self.vision.check_header(&header, frame.pixels.len()) {
            if !self.warned_mismatch {
                tracing::warn!("frame rejected: {m}");
                self.warned_mismatch = true;
            }
            inbox.reject(service::CAMERA_FRAME, RejectReason::Range);
            return Ok(Flow::Continue);
        }
        // One view of the frame serves the indexes and, once they are sent, the collision
        // watch.
        let mat = crate::frame_view(&header, frame.pixels, &mut self.packed).map_err(failed)?;
        let result = self
            .vision
            .step(&mat, &header, now_ns, self.phase)
            .map_err(failed)?;
        if let Some(dir) = &self.params.overlay_dir
            && header
                .frame_index
                .is_multiple_of(u64::from(self.params.overlay_every))
        {
            crate::overlay::draw(&self.vision, &mat, &result.indexes, &mut self.overlay)
                .map_err(failed)?;
            let path = dir.join(format!("vision-{:06}.png", header.frame_index));
            imgcodecs::imwrite(&path, &self.overlay, &Vector::new()).map_err(failed)?;
        }
        out.send(service::VISION_INDEXES, result.indexes)?;
        for ev in result.events() {
            out.send(service::VISION_EVENT, *ev)?;
        }
        let collision = match self.watch.as_mut() {
            Some(w) => w
                .step(&mat, &self.vision, &result.indexes, self.phase)
                .map_err(failed)?,
            None => None,
        };
        if let Some(ev) = collision {
            tracing::info!(
                "collision: finger {} (a/n {:.2}) at frame {}",
                ev.index,
                ev.value,
                header.frame_index
            );
            out.send(service::VISION_EVENT, ev)?;
        }
        self.stage_ns[..stage::COUNT].copy_from_slice(&self.vision.stage_ns);
        Ok(Flow::Continue)
    }

    fn stage_ns(&self) -> [u32; 8] {
        self.stage_ns
    }

    fn state(&self) -> ProcessState {
        if self.late {
            ProcessState::Degraded
        } else {
            ProcessState::Running
        }
    }
}
