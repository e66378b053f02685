//! Each index of paper 000 measured by the image pipeline on synthetic frames whose answer is
//! known by construction (see `vision::synthetic`).

use opencv::core::{Mat, Rect, Vec3b};
use shm_types::{FrameHeader, Phase, PixelFormat, Stamp, VisionEventKind, VisionIndexes};
use vision::synthetic::{Scene, Shape};
use vision::{FrameMismatch, HsvRange, HsvRanges, StepOutput, Vision, VisionParams};

const W: u32 = 640;
const H: u32 = 480;

fn header(seq: u64) -> FrameHeader {
    FrameHeader {
        stamp: Stamp {
            seq,
            origin_ns: 1_000 * seq,
            ..Stamp::default()
        },
        frame_index: seq,
        width_px: W,
        height_px: H,
        stride_bytes: W * 3,
        pixel_format: PixelFormat::Bgr8.code(),
        ..FrameHeader::default()
    }
}

/// Fingers at x 250–289 and 350–389 (rows 160–279), touching a 60 × 80 object at x 290–349,
/// rows 180–259.
fn touching() -> Scene {
    Scene {
        width_px: W,
        height_px: H,
        left: Rect::new(250, 160, 40, 120),
        right: Rect::new(350, 160, 40, 120),
        object: Shape::Rect(Rect::new(290, 180, 60, 80)),
        texture: false,
    }
}

/// Fingers 50 px away from the object on either side.
fn open() -> Scene {
    Scene {
        left: Rect::new(200, 160, 40, 120),
        right: Rect::new(400, 160, 40, 120),
        ..touching()
    }
}

struct Rig {
    vision: Vision,
    seq: u64,
}

impl Rig {
    fn new(params: &VisionParams) -> Rig {
        Rig {
            vision: Vision::new(&VisionParams {
                width_px: W,
                height_px: H,
                ..params.clone()
            })
            .unwrap(),
            seq: 0,
        }
    }

    fn step(&mut self, scene: &Scene, phase: Phase) -> StepOutput {
        self.seq += 1;
        let pixels = scene.to_vec();
        let frame = Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, &pixels).unwrap();
        self.vision
            .step(&frame, &header(self.seq), 0, phase)
            .unwrap()
    }
}

fn kinds(out: &StepOutput) -> Vec<(VisionEventKind, u32)> {
    out.events()
        .iter()
        .map(|e| (VisionEventKind::try_from(e.kind).unwrap(), e.index))
        .collect()
}

#[test]
fn a_finger_moved_by_3_4_px_gives_ifg1_25() {
    let mut rig = Rig::new(&VisionParams::default());
    let a = open();
    rig.step(&a, Phase::Close);
    let mut b = a;
    b.left = Rect::new(a.left.x + 3, a.left.y + 4, a.left.width, a.left.height);
    let out = rig.step(&b, Phase::Close);
    // Eq. (1): 3² + 4² = 25 for the left finger; the right finger did not move: IfG1 = 25.
    assert!(
        (out.indexes.ifg[0] - 25.0).abs() < 1e-3,
        "IfG1 = {}",
        out.indexes.ifg[0]
    );
    // Both moved: 25 + (−2)² + 1² = 30.
    let mut c = b;
    c.right = Rect::new(b.right.x - 2, b.right.y + 1, b.right.width, b.right.height);
    let out = rig.step(&c, Phase::Close);
    assert!(
        (out.indexes.ifg[0] - 5.0).abs() < 1e-3,
        "only the right finger moved: IfG1 = {}",
        out.indexes.ifg[0]
    );
}

#[test]
fn the_object_moved_up_5_px_gives_ifg2_5_and_down_gives_minus_5() {
    let mut rig = Rig::new(&VisionParams::default());
    let a = open();
    let up = Scene {
        object: Shape::Rect(Rect::new(290, 175, 60, 80)),
        ..a
    };
    rig.step(&a, Phase::Close);
    let out = rig.step(&up, Phase::Close);
    assert!(
        (out.indexes.ifg[1] - 5.0).abs() < 1e-3,
        "IfG2 = {}",
        out.indexes.ifg[1]
    );
    let out = rig.step(&a, Phase::Close);
    assert!(
        (out.indexes.ifg[1] + 5.0).abs() < 1e-3,
        "IfG2 = {}",
        out.indexes.ifg[1]
    );
}

#[test]
fn ifg3_is_the_u_motion_of_the_tracked_contour_points() {
    let mut rig = Rig::new(&VisionParams::default());
    let textured = |x: i32, y: i32| Scene {
        object: Shape::Rect(Rect::new(x, y, 60, 80)),
        texture: true,
        ..open()
    };
    rig.step(&textured(290, 180), Phase::Close);
    // Every contour point moves 3 px along u: IfG3 = (1/N) Σ |3| = 3.
    let out = rig.step(&textured(293, 180), Phase::Close);
    assert!(
        out.indexes.tracked_points > 100,
        "tracked {}",
        out.indexes.tracked_points
    );
    assert!(
        (out.indexes.ifg[2] - 3.0).abs() < 0.25,
        "IfG3 = {}",
        out.indexes.ifg[2]
    );
    // A 4 px motion along v moves no point along u: IfG3 ≈ 0, whereas a Euclidean
    // displacement would give 4.
    let out = rig.step(&textured(293, 184), Phase::Close);
    assert!(out.indexes.ifg[2] < 0.3, "IfG3 = {}", out.indexes.ifg[2]);
    // Standing still: 0.
    let out = rig.step(&textured(293, 184), Phase::Close);
    assert!(out.indexes.ifg[2] < 0.05, "IfG3 = {}", out.indexes.ifg[2]);
}

#[test]
fn a_known_covered_hand_area_gives_ifg4() {
    // With the default clean-up: the hand's closing must not fill the notch the object cuts
    // into the finger, or eq. (6) would miss the pixels it covers.
    let mut rig = Rig::new(&VisionParams::default());
    let out = rig.step(&touching(), Phase::Close);
    assert_eq!(kinds(&out), [(VisionEventKind::Contact, 0)]);
    // H(0) = 2 fingers × 40 × 120 = 9600 px, latched at contact.
    assert_eq!(rig.vision.hand_area_at_contact(), 9600);
    // The object spreads 10 px over the left finger: 10 × 80 = 800 hand pixels hidden.
    // H(t) = 8800, O(t) = 70 × 80 = 5600: IfG4 = (9600 − 8800) / 5600 = 0.142857.
    let spread = Scene {
        object: Shape::Rect(Rect::new(280, 180, 70, 80)),
        ..touching()
    };
    let out = rig.step(&spread, Phase::Grasp);
    assert_eq!(out.indexes.hand_area_px, 8800);
    assert_eq!(out.indexes.object_area_px, 5600);
    assert!(
        (out.indexes.ifg[3] - 800.0 / 5600.0).abs() < 1e-6,
        "IfG4 = {}",
        out.indexes.ifg[3]
    );
}

#[test]
fn contours_overlap_by_a_known_number_of_pixels() {
    // One finger x 100–149 and the object from x 150 + gap, both rows 100–139. Outlines are
    // 1 px, dilated by 1 px (3 × 3): the finger's right edge covers x 148–150, the object's left
    // edge x (149 + gap)–(151 + gap), both over rows 99–140 (42 rows).
    let params = VisionParams {
        contour_radius_px: 1,
        contact_overlap_px: 20,
        ..VisionParams::default()
    };
    let scene = |gap: i32| Scene {
        width_px: W,
        height_px: H,
        left: Rect::new(100, 100, 50, 40),
        right: Rect::new(0, 0, 0, 0),
        object: Shape::Rect(Rect::new(150 + gap, 100, 50, 40)),
        texture: false,
    };
    for (gap, expected) in [(0, 2 * 42), (1, 42), (2, 0)] {
        let mut rig = Rig::new(&params);
        let out = rig.step(&scene(gap), Phase::Close);
        assert_eq!(out.indexes.overlap_px, expected, "gap {gap}");
        assert_eq!(
            out.indexes.flags & VisionIndexes::CONTACT != 0,
            expected >= 20,
            "gap {gap}"
        );
        assert_eq!(out.events().len(), usize::from(expected >= 20), "gap {gap}");
    }
}

#[test]
fn closing_stops_when_the_hand_stands_still_for_three_frames() {
    let mut rig = Rig::new(&VisionParams::default());
    assert!(rig.step(&open(), Phase::Close).events().is_empty());
    let out = rig.step(&touching(), Phase::Close);
    assert_eq!(kinds(&out), [(VisionEventKind::Contact, 0)]);
    // IfG1 = 0 < 1 on the next frames; the third one stops the closing with index 1.
    assert!(rig.step(&touching(), Phase::Grasp).events().is_empty());
    assert!(rig.step(&touching(), Phase::Grasp).events().is_empty());
    let out = rig.step(&touching(), Phase::Grasp);
    assert_eq!(kinds(&out), [(VisionEventKind::StopClosing, 1)]);
    assert_eq!(
        out.events()[0].stamp.origin_ns,
        5_000,
        "the event carries the frame's capture stamp"
    );
    // Sent once per grasp.
    assert!(rig.step(&touching(), Phase::Grasp).events().is_empty());
}

#[test]
fn an_object_lifted_by_the_fingers_stops_the_closing_with_ifg2() {
    let mut rig = Rig::new(&VisionParams::default());
    rig.step(&open(), Phase::Close);
    rig.step(&touching(), Phase::Close);
    let lifted = Scene {
        object: Shape::Rect(Rect::new(290, 176, 60, 80)),
        ..touching()
    };
    let out = rig.step(&lifted, Phase::Grasp);
    assert_eq!(kinds(&out), [(VisionEventKind::StopClosing, 2)]);
    assert!((out.events()[0].value - 4.0).abs() < 1e-3);
}

#[test]
fn slip_fires_once_past_its_threshold_and_rereferences_after_tightening() {
    let mut rig = Rig::new(&VisionParams {
        slip_threshold_px: 6.0,
        ..VisionParams::default()
    });
    let at = |y: i32| Scene {
        object: Shape::Rect(Rect::new(290, y, 60, 80)),
        ..touching()
    };
    // l(0): hand centroid = midpoint of (269.5, 219.5) and (369.5, 219.5) = (319.5, 219.5),
    // object centroid (319.5, 219.5): l(0) = 0.
    let out = rig.step(&at(180), Phase::Transport);
    assert!(out.indexes.flags & VisionIndexes::REFERENCED != 0);
    assert!(out.indexes.l_diff_px.abs() < 1e-3);
    let out = rig.step(&at(184), Phase::Transport);
    assert!(out.events().is_empty(), "l_diff ≈ 4 < 6");
    let out = rig.step(&at(188), Phase::Transport);
    assert_eq!(kinds(&out), [(VisionEventKind::Slip, 0)]);
    // Object centroid now (319.5, 227.5): l(t) = 8, l_diff = 8 − 0 = 8.
    assert!(
        (out.events()[0].value - 8.0).abs() < 1e-3,
        "l_diff = {}",
        out.events()[0].value
    );
    assert!(
        rig.step(&at(189), Phase::Transport).events().is_empty(),
        "one event per crossing"
    );
    rig.vision.tightened();
    let out = rig.step(&at(189), Phase::Transport);
    assert!(
        out.indexes.l_diff_px.abs() < 1e-3,
        "l(0) re-referenced: l_diff = {}",
        out.indexes.l_diff_px
    );
    let out = rig.step(&at(197), Phase::Transport);
    assert_eq!(kinds(&out), [(VisionEventKind::Slip, 0)]);
}

#[test]
fn a_changed_bounding_box_height_is_a_rotation() {
    let mut rig = Rig::new(&VisionParams {
        rotation_threshold_px: 6.0,
        ..VisionParams::default()
    });
    let tall = |h: i32| Scene {
        object: Shape::Rect(Rect::new(290, 180, 60, h)),
        ..touching()
    };
    rig.step(&tall(80), Phase::Transport);
    assert!(rig.step(&tall(75), Phase::Transport).events().is_empty());
    let out = rig.step(&tall(70), Phase::Transport);
    // Eq. (8): |70 − 80| = 10 > 6.
    assert!(
        kinds(&out).contains(&(VisionEventKind::Rotation, 0)),
        "{:?}",
        kinds(&out)
    );
    let e = out
        .events()
        .iter()
        .find(|e| e.kind == VisionEventKind::Rotation.code())
        .unwrap();
    assert_eq!(e.value, 10.0);
}

#[test]
fn frames_that_do_not_fit_the_configuration_are_refused() {
    let vision = Vision::new(&VisionParams {
        width_px: W,
        height_px: H,
        ..VisionParams::default()
    })
    .unwrap();
    let good = header(1);
    assert_eq!(vision.check_header(&good, (W * H * 3) as usize), Ok(()));
    let small = FrameHeader {
        width_px: 320,
        height_px: 240,
        stride_bytes: 960,
        ..good
    };
    assert!(matches!(
        vision.check_header(&small, 320 * 240 * 3),
        Err(FrameMismatch::Size {
            got: (320, 240),
            ..
        })
    ));
    let mono = FrameHeader {
        pixel_format: PixelFormat::Mono8.code(),
        ..good
    };
    assert!(matches!(
        vision.check_header(&mono, (W * H * 3) as usize),
        Err(FrameMismatch::Format { .. })
    ));
    assert!(matches!(
        vision.check_header(&good, 100),
        Err(FrameMismatch::Short { .. })
    ));
    let overlapping = FrameHeader {
        stride_bytes: W,
        ..good
    };
    assert!(matches!(
        vision.check_header(&overlapping, (W * H * 3) as usize),
        Err(FrameMismatch::Stride { .. })
    ));
}

#[test]
fn padded_rows_give_the_same_indexes_as_packed_ones() {
    let scene = open();
    let stride = (W * 3 + 64) as usize;
    let mut padded = vec![7u8; stride * H as usize];
    scene.render(&mut padded, stride);
    let mut vision = Vision::new(&VisionParams {
        width_px: W,
        height_px: H,
        ..VisionParams::default()
    })
    .unwrap();
    let h = FrameHeader {
        stride_bytes: stride as u32,
        ..header(1)
    };
    vision.check_header(&h, padded.len()).unwrap();
    let mut packed = Vec::new();
    let frame = vision::frame_view(&h, &padded, &mut packed).unwrap();
    let a = vision.step(&frame, &h, 0, Phase::Close).unwrap();
    let mut rig = Rig::new(&VisionParams::default());
    let b = rig.step(&scene, Phase::Close);
    assert_eq!(a.indexes.hand_area_px, 9600);
    assert_eq!(
        (a.indexes.hand_area_px, a.indexes.object_area_px),
        (b.indexes.hand_area_px, b.indexes.object_area_px)
    );
    assert_eq!(a.indexes.object_centroid_px, b.indexes.object_centroid_px);
}

#[test]
fn a_two_colour_gripper_is_one_hand_when_both_ranges_are_given() {
    // The right finger painted green (BGR 40, 200, 40: OpenCV hue 60), the left one the
    // simulated cell's blue: with both ranges the hand is both fingers, its centroid midway
    // between them (u = 320); with the blue range alone it is the left finger (u = 269.5).
    let scene = touching();
    let mut pixels = scene.to_vec();
    paint(&mut pixels, scene.right, [40, 200, 40]);
    let frame = Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, &pixels).unwrap();
    let blue = VisionParams::default().hand_hsv.ranges()[0];
    let green = HsvRange {
        lo: [50, 120, 50],
        hi: [70, 255, 255],
    };
    let centroid = |hand: HsvRanges| {
        let mut v = Vision::new(&VisionParams {
            width_px: W,
            height_px: H,
            hand_hsv: hand,
            ..VisionParams::default()
        })
        .unwrap();
        let out = v.step(&frame, &header(1), 0, Phase::Close).unwrap();
        (out.indexes.hand_centroid_px, out.indexes.hand_area_px)
    };
    let (both, both_area) = centroid(HsvRanges::new(vec![blue, green]).unwrap());
    assert!((both[0] - 319.5).abs() < 0.6, "two-range centroid {both:?}");
    assert_eq!(both_area, 2 * 40 * 120);
    let (one, one_area) = centroid(blue.into());
    assert!((one[0] - 269.5).abs() < 0.6, "one-range centroid {one:?}");
    assert_eq!(one_area, 40 * 120);
}

/// Paints `rect` of `pixels` (a W × H BGR frame) in `bgr`.
fn paint(pixels: &mut [u8], rect: Rect, bgr: [u8; 3]) {
    for v in rect.y..rect.y + rect.height {
        for u in rect.x..rect.x + rect.width {
            let i = (v as usize * W as usize + u as usize) * 3;
            pixels[i..i + 3].copy_from_slice(&bgr);
        }
    }
}

/// The object's area and bounding box (x, y, w, h) in `pixels` with `params`.
fn object_of(pixels: &[u8], params: &VisionParams) -> (u32, [f32; 4]) {
    let frame = Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, pixels).unwrap();
    let mut v = Vision::new(&VisionParams {
        width_px: W,
        height_px: H,
        ..params.clone()
    })
    .unwrap();
    let out = v.step(&frame, &header(1), 0, Phase::Transport).unwrap();
    (out.indexes.object_area_px, out.indexes.object_bbox_px)
}

fn without_clean_up() -> VisionParams {
    VisionParams {
        mask_open_px: 0,
        mask_close_px: 0,
        ..VisionParams::default()
    }
}

#[test]
fn the_opening_removes_a_one_pixel_spur_that_would_stretch_the_bounding_box() {
    // A 1 px wide streak of the object's colour (a reflection along an edge) 30 px long,
    // standing on the object's top edge: as thresholded it joins the object's region and its
    // bounding box grows by 30 px. Cleaned, the streak is gone; the closing that comes first
    // rounds the corners at its foot into a 1 px bump, which is all that is left of it.
    let scene = touching();
    let mut pixels = scene.to_vec();
    paint(
        &mut pixels,
        Rect::new(320, 150, 1, 30),
        vision::synthetic::OBJECT_BGR,
    );
    let (_, raw) = object_of(&pixels, &without_clean_up());
    assert_eq!(
        raw[3], 110.0,
        "the spur joins the region as thresholded: {raw:?}"
    );
    let (area, cleaned) = object_of(&pixels, &VisionParams::default());
    assert_eq!([cleaned[0], cleaned[2]], [290.0, 60.0], "{cleaned:?}");
    assert!(
        (179.0..=180.0).contains(&cleaned[1]) && cleaned[1] + cleaned[3] == 260.0,
        "at most a 1 px bump is left of the spur: {cleaned:?}"
    );
    assert!(
        (60 * 80..=60 * 80 + 6).contains(&area),
        "the object keeps its area and at most the bump: {area}"
    );
    // Without the spur a rectangle is left exactly as it was.
    let (area, plain) = object_of(&scene.to_vec(), &VisionParams::default());
    assert_eq!(plain, [290.0, 180.0, 60.0, 80.0]);
    assert_eq!(area, 60 * 80);
}

#[test]
fn the_closing_bridges_a_rim_that_splits_the_object_for_a_frame() {
    // A 3 px band of background across the object 20 px below its top (a rim catching the
    // light, a lid's edge): as thresholded the largest region is the lower part, 57 px high,
    // and eq. (8) would read the lost top as a rotation; closed with the default 5 px
    // ellipse the object is whole again.
    let scene = touching();
    let mut pixels = scene.to_vec();
    paint(
        &mut pixels,
        Rect::new(290, 200, 60, 3),
        vision::synthetic::BACKGROUND_BGR,
    );
    let (_, raw) = object_of(&pixels, &without_clean_up());
    assert_eq!(
        raw[3], 57.0,
        "as thresholded the rim splits the object: {raw:?}"
    );
    let (_, cleaned) = object_of(&pixels, &VisionParams::default());
    assert_eq!(cleaned, [290.0, 180.0, 60.0, 80.0]);
}

#[test]
fn the_default_clean_up_keeps_a_chip_sized_object_whole() {
    // Paper 000's smallest food, the chip, is about 280 px at the simulated cell's 320 × 256:
    // an ellipse of 21 × 17 px. The default opening and closing keep its area within 3 % and
    // its bounding box to the pixel.
    let scene = Scene {
        width_px: W,
        height_px: H,
        left: Rect::new(270, 160, 10, 40),
        right: Rect::new(361, 160, 10, 40),
        object: Shape::Ellipse {
            cu: 320.0,
            cv: 180.0,
            a: 10.5,
            b: 8.5,
        },
        texture: true,
    };
    let pixels = scene.to_vec();
    let (raw_area, raw_box) = object_of(&pixels, &without_clean_up());
    assert!((260..300).contains(&raw_area), "chip area {raw_area}");
    let (area, bbox) = object_of(&pixels, &VisionParams::default());
    assert!(
        (area as f32 - raw_area as f32).abs() <= 0.03 * raw_area as f32,
        "clean-up changed the chip from {raw_area} to {area} px"
    );
    assert_eq!(bbox, raw_box);
}

#[test]
fn specks_of_the_hands_colour_are_dropped_before_the_closing_could_join_them() {
    // A field of 2 × 2 px flecks in the fingers' colour 3 px apart (a shaded table caught by a
    // skin-coloured range), far from the hand: each is below min_region_px and so is noise; a
    // closing alone would join them into a 40 × 40 px region that counts as hand.
    let scene = touching();
    let mut pixels = scene.to_vec();
    for y in (400..440).step_by(4) {
        for x in (40..80).step_by(4) {
            paint(
                &mut pixels,
                Rect::new(x, y, 2, 2),
                vision::synthetic::HAND_BGR,
            );
        }
    }
    let frame = Mat::new_rows_cols_with_bytes::<Vec3b>(H as i32, W as i32, &pixels).unwrap();
    for params in [without_clean_up(), VisionParams::default()] {
        let mut v = Vision::new(&VisionParams {
            width_px: W,
            height_px: H,
            ..params.clone()
        })
        .unwrap();
        let out = v.step(&frame, &header(1), 0, Phase::Close).unwrap();
        assert_eq!(
            out.indexes.hand_area_px,
            2 * 40 * 120,
            "the flecks joined the hand with {params:?}"
        );
    }
}
