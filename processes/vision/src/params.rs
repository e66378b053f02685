//! The `[process.params]` of a vision process. Paper 000 gives no threshold values; every one
//! is a named parameter here, with a default for the simulated cell's colours.

use serde::{Deserialize, Serialize};
use shm_types::PixelFormat;

use crate::VisionError;

/// An HSV box in OpenCV's 8-bit scale: H 0–179 (degrees / 2), S and V 0–255. When `lo[0] >
/// hi[0]` the hue range wraps around 180 (reds: e.g. `lo = [170, …]`, `hi = [10, …]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HsvRange {
    /// Lower bound (H, S, V), inclusive.
    pub lo: [u8; 3],
    /// Upper bound (H, S, V), inclusive.
    pub hi: [u8; 3],
}

impl HsvRange {
    /// Parses `"H,S,V:H,S,V"` (lower:upper), as the offline command's flags take it.
    pub fn parse(text: &str) -> Result<Self, String> {
        let accepted = "expected \"H,S,V:H,S,V\" (lower:upper) with H 0–179 and S, V 0–255, e.g. \"100,80,40:130,255,255\"";
        let (lo, hi) = text
            .split_once(':')
            .ok_or_else(|| format!("\"{text}\": {accepted}"))?;
        let triple = |s: &str| -> Result<[u8; 3], String> {
            let parts: Vec<&str> = s.split(',').map(str::trim).collect();
            if parts.len() != 3 {
                return Err(format!("\"{text}\": {accepted}"));
            }
            let mut out = [0u8; 3];
            for (o, p) in out.iter_mut().zip(parts) {
                *o = p
                    .parse()
                    .map_err(|_| format!("\"{text}\": \"{p}\" is not 0–255; {accepted}"))?;
            }
            Ok(out)
        };
        let range = HsvRange {
            lo: triple(lo)?,
            hi: triple(hi)?,
        };
        range.validate("value").map_err(|e| e.to_string())?;
        Ok(range)
    }

    fn validate(&self, key: &str) -> Result<(), VisionError> {
        if self.lo[0] > 179 || self.hi[0] > 179 {
            return Err(VisionError::Param {
                key: key.to_string(),
                message: "hue is 0–179 in OpenCV's 8-bit HSV".into(),
            });
        }
        if self.lo[1] > self.hi[1] || self.lo[2] > self.hi[2] {
            return Err(VisionError::Param {
                key: key.to_string(),
                message: format!(
                    "lower S, V {:?} must not exceed upper S, V {:?}",
                    &self.lo[1..],
                    &self.hi[1..]
                ),
            });
        }
        Ok(())
    }

    /// Whether the hue range wraps around 180.
    pub fn wraps(&self) -> bool {
        self.lo[0] > self.hi[0]
    }
}

/// One or several HSV ranges: a region is the union of their pixels (a gripper whose two
/// fingers differ in colour, an object of two colours). In a graph file either one table
/// (`hand_hsv = { lo = […], hi = […] }`) or an array of them (`hand_hsv = [{ … }, { … }]`).
#[derive(Debug, Clone, PartialEq)]
pub struct HsvRanges(Vec<HsvRange>);

impl HsvRanges {
    /// The union of `ranges`; at least one.
    pub fn new(ranges: Vec<HsvRange>) -> Result<HsvRanges, String> {
        if ranges.is_empty() {
            return Err("at least one HSV range { lo = [H, S, V], hi = [H, S, V] }".into());
        }
        Ok(HsvRanges(ranges))
    }

    /// The ranges, first to last.
    pub fn ranges(&self) -> &[HsvRange] {
        &self.0
    }

    fn validate(&self, key: &str) -> Result<(), VisionError> {
        match self.0.as_slice() {
            [one] => one.validate(key),
            many => {
                for (i, r) in many.iter().enumerate() {
                    r.validate(&format!("{key}[{i}]"))?;
                }
                Ok(())
            }
        }
    }
}

impl From<HsvRange> for HsvRanges {
    fn from(r: HsvRange) -> HsvRanges {
        HsvRanges(vec![r])
    }
}

impl Serialize for HsvRanges {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.0.as_slice() {
            [one] => one.serialize(s),
            many => many.serialize(s),
        }
    }
}

impl<'de> Deserialize<'de> for HsvRanges {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<HsvRanges, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum OneOrMany {
            One(HsvRange),
            Many(Vec<HsvRange>),
        }
        match OneOrMany::deserialize(d).map_err(|_| {
            serde::de::Error::custom(
                "expected an HSV range { lo = [H, S, V], hi = [H, S, V] } or an array of them",
            )
        })? {
            OneOrMany::One(r) => Ok(r.into()),
            OneOrMany::Many(v) => HsvRanges::new(v).map_err(serde::de::Error::custom),
        }
    }
}

/// Pixel formats vision reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameFormat {
    /// Blue, green, red.
    Bgr8,
    /// Red, green, blue.
    Rgb8,
}

impl FrameFormat {
    /// The shared-memory code.
    pub fn pixel_format(self) -> PixelFormat {
        match self {
            FrameFormat::Bgr8 => PixelFormat::Bgr8,
            FrameFormat::Rgb8 => PixelFormat::Rgb8,
        }
    }
}

/// Everything a [`crate::Vision`] is configured with.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct VisionParams {
    /// Frame width the camera is configured for; other frames are rejected.
    pub width_px: u32,
    /// Frame height.
    pub height_px: u32,
    /// Pixel format.
    pub format: FrameFormat,
    /// HSV range(s) of the hand (both fingers): one, or several whose union is the hand.
    pub hand_hsv: HsvRanges,
    /// HSV range(s) of the object.
    pub object_hsv: HsvRanges,
    /// Regions smaller than this are noise and ignored, pixels.
    pub min_region_px: u32,
    /// Side of the square kernel of the morphological opening of each thresholded mask (after
    /// its closing), pixels: it removes specks, streaks and spurs narrower than the kernel
    /// before the contours are found. 0 (or 1) = none; both 0 is paper 000's masks as
    /// thresholded (§III-C filters regions by size only).
    pub mask_open_px: u32,
    /// Side of the elliptical kernel of the closing that comes first: it bridges gaps and pores
    /// narrower than the kernel (never across the other region's colour), so a rim or a
    /// highlight that splits an object's region for a frame does not make its bounding box
    /// (eq. 8) flicker. 0 (or 1) = none.
    pub mask_close_px: u32,
    /// Contour lines are drawn 1 px wide and then dilated by this radius before they are
    /// intersected (§III-C): regions of different colour never share a pixel, so their outlines
    /// only overlap once they lie within about twice this radius of each other.
    pub contour_radius_px: u32,
    /// Contact when at least this many hand and object contour pixels overlap (§III-C).
    pub contact_overlap_px: u32,
    /// IfG1 threshold: the hand stands still below it, pixels² (eq. 3).
    pub ifg1_threshold: f32,
    /// Consecutive frames IfG1 must stay below its threshold ("during a certain time").
    pub ifg1_frames: u32,
    /// IfG2 threshold, pixels per frame of upward object motion (eq. 4).
    pub ifg2_threshold: f32,
    /// IfG3 threshold, mean |Δu| of the object's contour points, pixels per frame (eq. 5).
    pub ifg3_threshold: f32,
    /// IfG4 threshold, occluded hand area over object area (eq. 6).
    pub ifg4_threshold: f32,
    /// Slip when l_diff exceeds this during transport, pixels (eq. 7).
    pub slip_threshold_px: f32,
    /// Rotation when h_diff exceeds this during transport, pixels (eq. 8).
    pub rotation_threshold_px: f32,
    /// After a raise of the grip (by either channel), l(0) and h(0) are taken again from the
    /// first frame captured this long after the command, and earlier frames raise no slip or
    /// rotation event, milliseconds. 0: after a vision tightening only, from the next frame
    /// (000 §III-E as printed).
    pub rereference_settle_ms: u64,
    /// Most contour points tracked for IfG3 (the contour is subsampled evenly).
    pub max_tracked_points: u32,
    /// Lucas–Kanade window side, pixels (odd).
    pub lk_window_px: u32,
    /// Pyramid levels above the base image for Lucas–Kanade.
    pub lk_levels: u32,
    /// A point whose Lucas–Kanade residual exceeds this is not counted as tracked.
    pub lk_max_error: f32,
    /// Process and offline runs: write overlay PNGs into this folder (none when absent).
    pub overlay_dir: Option<std::path::PathBuf>,
    /// Write an overlay for every n-th frame.
    pub overlay_every: u32,
    /// Paper 002's collision watch during the approach: check every n-th frame of the
    /// `Approach` phase (2 = every 2nd, as the paper's detector ran on alternate frames);
    /// 0 = off.
    pub collision_every: u32,
    /// The watch's guard against flow noise: a moving or colliding cluster needs this share of
    /// the samples a square of the object's size holds
    /// ([`crate::collision::CollisionParams::min_cluster_share`]). 0 = only the fixed count of
    /// samples, as before real footage was tried (paper 002 gives no guard).
    pub collision_min_cluster_share: f32,
}

impl Default for VisionParams {
    fn default() -> Self {
        VisionParams {
            width_px: 640,
            height_px: 480,
            format: FrameFormat::Bgr8,
            // The simulated cell paints the fingers blue and the object red-orange.
            hand_hsv: HsvRange {
                lo: [100, 120, 50],
                hi: [130, 255, 255],
            }
            .into(),
            object_hsv: HsvRange {
                lo: [170, 120, 50],
                hi: [20, 255, 255],
            }
            .into(),
            min_region_px: 50,
            // Small enough to keep paper 000's smallest food (the chip, ≈ 280 px at 320×256)
            // whole; see docs/vision-offline.md, "Mask clean-up".
            mask_open_px: 3,
            mask_close_px: 5,
            contour_radius_px: 2,
            contact_overlap_px: 20,
            ifg1_threshold: 1.0,
            ifg1_frames: 3,
            ifg2_threshold: 2.0,
            ifg3_threshold: 1.0,
            ifg4_threshold: 0.15,
            slip_threshold_px: 6.0,
            rotation_threshold_px: 6.0,
            rereference_settle_ms: 0,
            max_tracked_points: 200,
            lk_window_px: 21,
            lk_levels: 3,
            lk_max_error: 30.0,
            overlay_dir: None,
            overlay_every: 10,
            collision_every: 2,
            collision_min_cluster_share: crate::collision::CollisionParams::default()
                .min_cluster_share,
        }
    }
}

impl runtime::Validate for VisionParams {
    fn validate_params(&self, _entry: &runtime::ProcessSpec) -> Result<(), runtime::Invalid> {
        self.validate().map_err(|e| match e {
            VisionError::Param { key, message } => runtime::Invalid::new(key, message),
            other => runtime::Invalid::new("", other.to_string()),
        })
    }
}

impl VisionParams {
    /// The collision watch's settings for these frames: the flow about 160 px wide
    /// ([`crate::collision::CollisionParams::for_width`]) and this graph's guard.
    pub fn collision_params(&self) -> crate::collision::CollisionParams {
        crate::collision::CollisionParams {
            min_cluster_share: self.collision_min_cluster_share,
            ..crate::collision::CollisionParams::for_width(self.width_px)
        }
    }

    /// Checks ranges the types cannot; the error names the key and what is accepted.
    pub fn validate(&self) -> Result<(), VisionError> {
        let bad = |key: &str, message: String| {
            Err(VisionError::Param {
                key: key.to_string(),
                message,
            })
        };
        if !(16..=8192).contains(&self.width_px) || !(16..=8192).contains(&self.height_px) {
            return bad(
                "width_px/height_px",
                format!("{}×{} is outside 16–8192 px", self.width_px, self.height_px),
            );
        }
        self.hand_hsv.validate("hand_hsv")?;
        self.object_hsv.validate("object_hsv")?;
        if self.ifg1_frames == 0 {
            return bad("ifg1_frames", "must be at least 1".into());
        }
        if self.lk_window_px < 3 || self.lk_window_px.is_multiple_of(2) {
            return bad(
                "lk_window_px",
                format!("{} must be odd and at least 3", self.lk_window_px),
            );
        }
        if self.lk_levels > 8 {
            return bad("lk_levels", format!("{} exceeds 8", self.lk_levels));
        }
        if self.max_tracked_points == 0 || self.max_tracked_points > 10_000 {
            return bad(
                "max_tracked_points",
                format!("{} is outside 1–10000", self.max_tracked_points),
            );
        }
        if self.collision_every > 1000 {
            return bad(
                "collision_every",
                format!("{} exceeds 1000 (0 = off)", self.collision_every),
            );
        }
        if !(0.0..=1.0).contains(&self.collision_min_cluster_share) {
            return bad(
                "collision_min_cluster_share",
                format!("{} is outside 0–1", self.collision_min_cluster_share),
            );
        }
        if self.overlay_every == 0 {
            return bad("overlay_every", "must be at least 1".into());
        }
        for (key, v) in [
            ("mask_open_px", self.mask_open_px),
            ("mask_close_px", self.mask_close_px),
        ] {
            if v > 31 || (v > 1 && v.is_multiple_of(2)) {
                return bad(
                    key,
                    format!("{v}: 0 (none) or an odd kernel side up to 31 px (3, 5, 7, …)"),
                );
            }
        }
        if self.contour_radius_px > 20 {
            return bad(
                "contour_radius_px",
                format!("{} exceeds 20", self.contour_radius_px),
            );
        }
        for (key, v) in [
            ("ifg1_threshold", self.ifg1_threshold),
            ("ifg2_threshold", self.ifg2_threshold),
            ("ifg3_threshold", self.ifg3_threshold),
            ("ifg4_threshold", self.ifg4_threshold),
            ("slip_threshold_px", self.slip_threshold_px),
            ("rotation_threshold_px", self.rotation_threshold_px),
            ("lk_max_error", self.lk_max_error),
        ] {
            if !v.is_finite() || v < 0.0 {
                return bad(key, format!("{v} must be a finite number ≥ 0"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_range_or_an_array_of_them_and_one_range_writes_back_as_one_table() {
        let p: VisionParams = toml::from_str(
            "hand_hsv = [{ lo = [100, 120, 50], hi = [130, 255, 255] }, { lo = [50, 120, 50], hi = [70, 255, 255] }]\n\
             object_hsv = { lo = [170, 120, 50], hi = [20, 255, 255] }",
        )
        .unwrap();
        assert_eq!(p.hand_hsv.ranges().len(), 2);
        assert_eq!(
            p.object_hsv.ranges(),
            VisionParams::default().object_hsv.ranges()
        );
        assert!(p.object_hsv.ranges()[0].wraps());
        let json = serde_json::to_value(&p).unwrap();
        assert!(json["object_hsv"].is_object(), "{}", json["object_hsv"]);
        assert_eq!(json["hand_hsv"].as_array().map(Vec::len), Some(2));
        let e = toml::from_str::<VisionParams>("hand_hsv = []").unwrap_err();
        assert!(e.to_string().contains("HSV range"), "{e}");
        let bad: VisionParams = toml::from_str(
            "hand_hsv = [{ lo = [100, 120, 50], hi = [130, 255, 255] }, { lo = [190, 0, 0], hi = [10, 255, 255] }]",
        )
        .unwrap();
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("hand_hsv[1]"), "{e}");
    }

    #[test]
    fn hsv_ranges_parse_from_flags_and_bad_ones_say_what_is_accepted() {
        let r = HsvRange::parse("100,80,40:130,255,255").unwrap();
        assert_eq!(
            r,
            HsvRange {
                lo: [100, 80, 40],
                hi: [130, 255, 255]
            }
        );
        assert!(!r.wraps());
        assert!(HsvRange::parse("170,80,40:10,255,255").unwrap().wraps());
        let e = HsvRange::parse("100,80:130,255,255").unwrap_err();
        assert!(e.contains("H,S,V:H,S,V"), "{e}");
        let e = HsvRange::parse("200,80,40:130,255,255").unwrap_err();
        assert!(e.contains("0–179"), "{e}");
    }

    #[test]
    fn defaults_validate_and_an_even_window_is_refused() {
        VisionParams::default().validate().unwrap();
        let p = VisionParams {
            lk_window_px: 20,
            ..VisionParams::default()
        };
        let e = p.validate().unwrap_err().to_string();
        assert!(e.contains("lk_window_px") && e.contains("odd"), "{e}");
        for (open, close, key) in [(4, 5, "mask_open_px"), (3, 33, "mask_close_px")] {
            let p = VisionParams {
                mask_open_px: open,
                mask_close_px: close,
                ..VisionParams::default()
            };
            let e = p.validate().unwrap_err().to_string();
            assert!(e.contains(key) && e.contains("odd"), "{e}");
        }
        for off in [0, 1] {
            let p = VisionParams {
                mask_open_px: off,
                mask_close_px: off,
                ..VisionParams::default()
            };
            p.validate().unwrap();
        }
    }
}
