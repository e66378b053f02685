//! The collision watch of the approach (paper 002 §IV-A), as the vision process and the
//! lock-step cell run it: on every `collision_every`-th frame of the `Approach` phase, after
//! that frame's indexes, [`CollisionDetector::check`] compares it with the last checked frame.
//!
//! Everything the detector needs comes from the frame and the paper-000 segmentation of the
//! same frame ([`Vision::hand_mask`], [`Vision::measurements`]), nothing from the cell:
//!
//! - the fingertips are the lowest hand pixels left and right of the split column of
//!   [`Vision`]'s finger centroids (the object's centroid column, else the hand's): the hand
//!   comes down onto the object, so its fingertips are its lowest points in the image;
//! - the hand's image motion is the displacement of the hand centroid since the last check, or,
//!   where the robot knows it, the hand's own motion projected into the image and summed over
//!   the frames since the last check ([`ApproachWatch::step_with_motion`]); straight down while
//!   it is below half a pixel (the approach's direction);
//! - the object's size is the larger side of its bounding box, or
//!   [`ApproachWatch::DEFAULT_OBJECT_PX`] while no object region is seen.

use opencv::core::{self, Mat, Rect};
use opencv::imgproc;
use opencv::prelude::*;
use shm_types::{Phase, VisionEvent, VisionEventKind, VisionIndexes};

use crate::VisionError;
use crate::collision::{Check, CollisionDetector, CollisionParams, HandView};
use crate::indexes::Uv;
use crate::pipeline::{Measurements, Vision};

/// The detector with its frame counter and the last hand position.
#[derive(Debug)]
pub struct ApproachWatch {
    detector: CollisionDetector,
    every: u32,
    frames: u32,
    in_approach: bool,
    last_hand: Option<Uv>,
    /// The known hand motion summed since the last check, when it is given.
    known_motion: Option<Uv>,
    last: Option<Check>,
    last_view: Option<HandView>,
    checks: u64,
}

impl ApproachWatch {
    /// Object size used for the area ahead of the hand while no object region is found, px.
    pub const DEFAULT_OBJECT_PX: f32 = 60.0;

    /// A watch checking every `every`-th approach frame (1 = every frame) of `width` × `height`
    /// frames configured as `vision` says.
    pub fn new(params: &CollisionParams, every: u32, vision: &Vision) -> Result<Self, VisionError> {
        if every == 0 {
            return Err(VisionError::Param {
                key: "collision_every".into(),
                message: "0 turns the watch off; a watch needs 1 or more".into(),
            });
        }
        let vp = vision.params();
        Ok(ApproachWatch {
            detector: CollisionDetector::new(params, vp.width_px, vp.height_px, vp.format)?,
            every,
            frames: 0,
            in_approach: false,
            last_hand: None,
            known_motion: None,
            last: None,
            last_view: None,
            checks: 0,
        })
    }

    /// The detector's last check (for overlays and timing), if any.
    pub fn last_check(&self) -> Option<&Check> {
        self.last.as_ref()
    }

    /// Checks made since start.
    pub fn checks(&self) -> u64 {
        self.checks
    }

    /// No reference frame, no last hand position, no summed motion.
    fn forget(&mut self) {
        self.detector.reset();
        self.last_hand = None;
        self.known_motion = None;
    }

    /// The hand as the last check placed it (fingertips, motion, the object's size).
    pub fn last_view(&self) -> Option<&HandView> {
        self.last_view.as_ref()
    }

    /// The detector (its clustering and sample positions, for overlays).
    pub fn detector(&self) -> &CollisionDetector {
        &self.detector
    }

    /// One frame that `vision` has just stepped on, with the `indexes` it published for it, in
    /// `phase`. Returns the `Collision` event (index = the colliding finger, stamped with the
    /// frame's capture time and sequence like the indexes) when one is detected.
    pub fn step(
        &mut self,
        frame: &(impl MatTraitConst + core::ToInputArray),
        vision: &Vision,
        indexes: &VisionIndexes,
        phase: Phase,
    ) -> Result<Option<VisionEvent>, VisionError> {
        self.step_with_motion(frame, vision, indexes, phase, None)
    }

    /// [`ApproachWatch::step`] with the hand's known image motion since the previous frame
    /// (pixels, from the robot's kinematics and the camera's calibration) instead of its
    /// segmented centroid's: it is summed over the frames between checks and orients the area
    /// ahead of the hand. `None` for a frame: the segmentation's motion, as without it.
    pub fn step_with_motion(
        &mut self,
        frame: &(impl MatTraitConst + core::ToInputArray),
        vision: &Vision,
        indexes: &VisionIndexes,
        phase: Phase,
        hand_motion: Option<Uv>,
    ) -> Result<Option<VisionEvent>, VisionError> {
        if phase != Phase::Approach {
            if self.in_approach {
                self.in_approach = false;
                self.forget();
            }
            return Ok(None);
        }
        if !self.in_approach {
            // A new approach (or the approach after a correction's retreat): no reference yet.
            self.in_approach = true;
            self.frames = 0;
            self.forget();
        }
        if let Some(d) = hand_motion {
            let sum = self.known_motion.unwrap_or_default();
            self.known_motion = Some(Uv::new(sum.u + d.u, sum.v + d.v));
        }
        self.frames += 1;
        if !(self.frames - 1).is_multiple_of(self.every) {
            return Ok(None);
        }
        let m = *vision.measurements();
        if !m.hand_found {
            // Nothing to place the area ahead of the hand with: the next check starts afresh.
            self.forget();
            return Ok(None);
        }
        let known = self
            .known_motion
            .take()
            .filter(|_| self.last_hand.is_some());
        let view = hand_view(vision.hand_mask(), &m, self.last_hand, known)?;
        let check = self.detector.check(frame, vision.hand_mask(), &view)?;
        self.last_hand = Some(m.hand);
        self.last_view = Some(view);
        if check.compared {
            self.checks += 1;
        }
        self.last = Some(check);
        Ok(check.collision.map(|c| VisionEvent {
            stamp: indexes.stamp,
            frame_seq: indexes.frame_seq,
            kind: VisionEventKind::Collision.code(),
            index: c.finger,
            value: c.ratio,
            threshold: self.detector.params().ratio,
        }))
    }
}

/// The hand as the detector needs it, from the segmentation of one frame (module docs), moving
/// by `known_motion` when the robot gives it, else by its centroid's displacement since
/// `last_hand`.
pub fn hand_view(
    hand_mask: &Mat,
    m: &Measurements,
    last_hand: Option<Uv>,
    known_motion: Option<Uv>,
) -> Result<HandView, VisionError> {
    let (rows, cols) = (hand_mask.rows(), hand_mask.cols());
    let split_u = if m.object_found { m.object.u } else { m.hand.u };
    let split = (split_u.round() as i32).clamp(0, cols);
    let lowest = |x0: i32, x1: i32, fallback: Uv| -> Result<Uv, VisionError> {
        if x1 <= x0 {
            return Ok(fallback);
        }
        let half = Mat::roi(hand_mask, Rect::new(x0, 0, x1 - x0, rows))?;
        let b = imgproc::bounding_rect(&half)?;
        if b.width == 0 || b.height == 0 {
            return Ok(fallback);
        }
        Ok(Uv::new(fallback.u, (b.y + b.height - 1) as f32))
    };
    let tips = [lowest(0, split, m.left)?, lowest(split, cols, m.right)?];
    let moved = match (known_motion, last_hand) {
        (Some(d), _) => Some(d),
        (None, Some(h)) => Some(Uv::new(m.hand.u - h.u, m.hand.v - h.v)),
        (None, None) => None,
    };
    let motion = match moved {
        Some(d) if d.u.hypot(d.v) >= 0.5 => d,
        _ => Uv::new(0.0, 1.0),
    };
    let object_size_px = if m.object_found {
        m.object_bbox.width.max(m.object_bbox.height) as f32
    } else {
        ApproachWatch::DEFAULT_OBJECT_PX
    };
    Ok(HandView {
        hand: tips[0].midpoint(tips[1]),
        fingertips: tips,
        object_size_px,
        motion,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use opencv::core::Scalar;

    /// A 320×240 hand mask with two fingers: columns 100–109 down to row 150 (left) and
    /// 200–209 down to row 170 (right), joined by a palm across rows 40–60.
    fn mask() -> Mat {
        let mut m =
            Mat::new_rows_cols_with_default(240, 320, core::CV_8UC1, Scalar::all(0.0)).unwrap();
        for r in [
            Rect::new(100, 40, 10, 111),
            Rect::new(200, 40, 10, 131),
            Rect::new(100, 40, 110, 21),
        ] {
            imgproc::rectangle(&mut m, r, Scalar::all(255.0), -1, imgproc::LINE_8, 0).unwrap();
        }
        m
    }

    fn measured(object: Option<Uv>) -> Measurements {
        Measurements {
            hand_found: true,
            object_found: object.is_some(),
            left: Uv::new(104.5, 80.0),
            right: Uv::new(204.5, 90.0),
            hand: Uv::new(154.5, 85.0),
            object: object.unwrap_or_default(),
            object_bbox: Rect::new(130, 175, 50, 30),
            ..Measurements::default()
        }
    }

    #[test]
    fn fingertips_are_the_lowest_hand_pixels_each_side_of_the_split() {
        let v = hand_view(&mask(), &measured(Some(Uv::new(155.0, 190.0))), None, None).unwrap();
        assert_eq!(v.fingertips[0], Uv::new(104.5, 150.0));
        assert_eq!(v.fingertips[1], Uv::new(204.5, 170.0));
        assert_eq!(v.hand, Uv::new(154.5, 160.0));
        // The larger side of the object's box; straight down without a previous position.
        assert_eq!(v.object_size_px, 50.0);
        assert_eq!(v.motion, Uv::new(0.0, 1.0));
    }

    #[test]
    fn motion_is_the_hand_centroid_displacement_and_no_object_uses_the_default_size() {
        let v = hand_view(&mask(), &measured(None), Some(Uv::new(150.5, 82.0)), None).unwrap();
        assert_eq!(v.motion, Uv::new(4.0, 3.0));
        assert_eq!(v.object_size_px, ApproachWatch::DEFAULT_OBJECT_PX);
        // Split at the hand's own column (154.5): the same two fingers.
        assert_eq!(v.fingertips[0].v, 150.0);
        assert_eq!(v.fingertips[1].v, 170.0);
        // Below half a pixel the hand counts as still: the approach's direction.
        let still = hand_view(&mask(), &measured(None), Some(Uv::new(154.3, 85.1)), None).unwrap();
        assert_eq!(still.motion, Uv::new(0.0, 1.0));
        // A known motion wins over the centroid's, and below half a pixel it counts as still.
        let known = Some(Uv::new(-6.0, 0.5));
        let v = hand_view(&mask(), &measured(None), Some(Uv::new(150.5, 82.0)), known).unwrap();
        assert_eq!(v.motion, Uv::new(-6.0, 0.5));
        let tiny = Some(Uv::new(0.2, 0.2));
        let v = hand_view(&mask(), &measured(None), Some(Uv::new(150.5, 82.0)), tiny).unwrap();
        assert_eq!(v.motion, Uv::new(0.0, 1.0));
    }

    #[test]
    fn a_watch_that_never_checks_is_refused() {
        let vision = Vision::new(&crate::VisionParams::default()).unwrap();
        let e = ApproachWatch::new(&CollisionParams::default(), 0, &vision).unwrap_err();
        assert!(e.to_string().contains("collision_every"), "{e}");
    }
}
