//! Hostile frame headers in a recording played by the `file` backend: the crafted ones that
//! broke it (stride 0 panicked; 70000×70000 made OpenCV reserve 14.7 GB), and 20 000 seeded
//! random headers and image data through the frame decoder and the `Mat` the file backend
//! makes of each frame. No input may panic, and no single allocation may exceed [`BOUND`].

#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::{Cell, RefCell};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::Instant;

use camera::file::{FileSource, frame_mat};
use opencv::prelude::*;
use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use recording::encode::{self, FrameScratch, ImageCodec};
use recording::read::{self, RecordedMessage};
use recording::writer::{ChannelDef, Recording, WriterOptions};
use shm_types::{FrameHeader, PixelFormat, Stamp};

/// The system allocator, counting the largest single request of each thread: the tests of this
/// binary run in parallel threads, and one test's large buffer is not another's.
struct Largest;

thread_local! {
    // A const-initialised Cell: reading it never allocates, and it is never destroyed.
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
}

// SAFETY: every method forwards to `System` with the caller's own arguments; the counter is a
// thread-local cell and never touches the memory.
unsafe impl GlobalAlloc for Largest {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: the caller upholds `GlobalAlloc::alloc`'s contract for `layout`.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        // SAFETY: as for `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by `System` with `layout` (every allocation goes there).
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        // SAFETY: `ptr` and `layout` come from `System` as above; the caller upholds the rest.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOC: Largest = Largest;

/// The largest single request of this thread so far.
fn largest() -> usize {
    LARGEST.with(Cell::get)
}

/// The largest single allocation allowed: 64 MiB, above the largest frame the camera
/// publishes (`recording::limits::MAX_FRAME_BYTES`, 36 MiB) and its base64 message (48 MiB).
/// OpenCV's own allocations go through `malloc`, not this allocator: they are bounded by the
/// image header checks made before `imdecode` and by the frame header checks made before a
/// `Mat` is created, which the crafted cases below assert by their errors.
const BOUND: usize = 64 << 20;

const CASES: u32 = 20_000;

/// Standard base64 with padding, for messages whose data no encoder would write.
fn base64(bytes: &[u8]) -> String {
    const ABC: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::new();
    for c in bytes.chunks(3) {
        let n = (u32::from(c[0]) << 16)
            | (u32::from(*c.get(1).unwrap_or(&0)) << 8)
            | u32::from(*c.get(2).unwrap_or(&0));
        for k in 0..4 {
            if k <= c.len() {
                out.push(ABC[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

/// A frame message as the recorder's JSON, with any header and any data.
fn frame_json(header: &FrameHeader, format: Option<&str>, data: &[u8]) -> Vec<u8> {
    let format = format.map_or(String::new(), |f| format!("\"format\":\"{f}\","));
    format!(
        "{{{format}\"header_raw\":\"{}\",\"data\":\"{}\"}}",
        base64(bytemuck::bytes_of(header)),
        base64(data)
    )
    .into_bytes()
}

fn header(w: u32, h: u32, stride: u32, format: u32) -> FrameHeader {
    FrameHeader {
        stamp: Stamp {
            seq: 1,
            origin_ns: 1_000_000_000,
            ..Stamp::default()
        },
        width_px: w,
        height_px: h,
        stride_bytes: stride,
        pixel_format: format,
        ..FrameHeader::default()
    }
}

/// A recording in `dir` with one `camera/frame` message: `json` under `schema_name`.
fn recording_of(dir: &Path, schema_name: &str, json: &[u8]) -> PathBuf {
    let channels = vec![ChannelDef {
        topic: "camera/frame".into(),
        schema_name: schema_name.into(),
        schema: encode::raw_image_schema(),
    }];
    let options = WriterOptions {
        dir: dir.to_path_buf(),
        name: "crafted".into(),
        chunk_bytes: 4096,
        zstd: true,
        max_bytes: 0,
        max_duration_ns: 0,
    };
    let mut rec = Recording::new(options, channels, Default::default(), Vec::new());
    let path = rec.open(0).unwrap().to_path_buf();
    rec.write(0, 1, 1_000_000_000, 0, json).unwrap();
    rec.close(&Default::default()).unwrap();
    path
}

/// The 8×4 bgr8 test frame and its PNG and JPEG files.
fn small_images() -> (FrameHeader, Vec<u8>, Vec<u8>, Vec<u8>) {
    let h = header(8, 4, 24, PixelFormat::Bgr8.code());
    let pixels: Vec<u8> = (0..96u32).map(|i| (i * 7) as u8).collect();
    let mut scratch = FrameScratch::default();
    let png = encode::compress_frame(
        &h,
        &pixels,
        ImageCodec::Png { compression: 1 },
        &mut scratch,
    )
    .unwrap()
    .to_vec();
    let jpeg = encode::compress_frame(&h, &pixels, ImageCodec::Jpeg { quality: 90 }, &mut scratch)
        .unwrap()
        .to_vec();
    (h, pixels, png, jpeg)
}

/// Opens `json` as a one-frame recording with the file backend; its error, which must come
/// with no allocation above 1 MiB.
fn refused_at_open(schema_name: &str, json: &[u8]) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = recording_of(dir.path(), schema_name, json);
    let before = largest();
    let e = FileSource::open(&path, None, false)
        .unwrap_err()
        .to_string();
    let after = largest();
    assert!(
        after <= before.max(1 << 20),
        "an allocation of {after} bytes while refusing: {e}"
    );
    e
}

#[test]
fn a_recorded_frame_with_stride_0_is_refused_not_a_panic() {
    let e = refused_at_open(
        encode::RAW_IMAGE,
        &frame_json(&header(4, 2, 0, PixelFormat::Bgr8.code()), None, &[]),
    );
    assert!(e.contains("crafted-000.mcap"), "{e}");
    assert!(e.contains("stride 0 bytes"), "{e}");
    assert!(e.contains("at least 12 bytes"), "{e}");
}

#[test]
fn a_recorded_frame_of_70000_by_70000_is_refused_before_any_pixel_buffer() {
    let e = refused_at_open(
        encode::RAW_IMAGE,
        &frame_json(
            &header(70_000, 70_000, 210_000, PixelFormat::Bgr8.code()),
            None,
            &[0; 64],
        ),
    );
    assert!(
        e.contains("70000×70000 px is outside the camera's limits"),
        "{e}"
    );
}

#[test]
fn a_png_declaring_70000_by_70000_in_a_small_frame_is_refused_before_opencv_decodes_it() {
    let (h, _, mut png, _) = small_images();
    // IHDR: width at bytes 16–19, height at 20–23 (big-endian).
    png[16..20].copy_from_slice(&70_000u32.to_be_bytes());
    png[20..24].copy_from_slice(&70_000u32.to_be_bytes());
    let e = refused_at_open(encode::COMPRESSED_IMAGE, &frame_json(&h, Some("png"), &png));
    assert!(
        e.contains(
            "the png image is 70000×70000 with 3 channel(s); the frame header says 8×4 bgr8"
        ),
        "{e}"
    );
}

#[test]
fn a_70000_by_70000_frame_with_a_png_of_that_size_is_refused_by_the_frame_limits() {
    let (_, _, mut png, _) = small_images();
    png[16..20].copy_from_slice(&70_000u32.to_be_bytes());
    png[20..24].copy_from_slice(&70_000u32.to_be_bytes());
    let huge = header(70_000, 70_000, 210_000, PixelFormat::Bgr8.code());
    let e = refused_at_open(
        encode::COMPRESSED_IMAGE,
        &frame_json(&huge, Some("png"), &png),
    );
    assert!(
        e.contains("70000×70000 px is outside the camera's limits"),
        "{e}"
    );
}

#[test]
fn a_jpeg_declaring_another_size_than_its_frame_is_refused_before_opencv_decodes_it() {
    let (h, _, _, jpeg) = small_images();
    let bigger = FrameHeader {
        width_px: 4000,
        height_px: 3000,
        stride_bytes: 12_000,
        ..h
    };
    let e = refused_at_open(
        encode::COMPRESSED_IMAGE,
        &frame_json(&bigger, Some("jpeg"), &jpeg),
    );
    assert!(e.contains("the jpeg image is 8×4"), "{e}");
}

#[test]
fn a_folder_image_declaring_70000_by_70000_is_refused_before_opencv_decodes_it() {
    let (_, _, mut png, _) = small_images();
    png[16..20].copy_from_slice(&70_000u32.to_be_bytes());
    png[20..24].copy_from_slice(&70_000u32.to_be_bytes());
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("a.png"), &png).unwrap();
    let before = largest();
    let e = FileSource::open(dir.path(), None, false)
        .unwrap_err()
        .to_string();
    assert!(largest() <= before.max(1 << 20), "{}", largest());
    assert!(e.contains("a.png"), "{e}");
    assert!(
        e.contains(
            "declares 70000×70000 px in its header: 70000×70000 px is outside the camera's limits"
        ),
        "{e}"
    );
}

fn runner(seed: u8) -> TestRunner {
    TestRunner::new_with_rng(
        Config {
            cases: CASES,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
    )
}

/// A side: mostly around the test image's and the limits, sometimes anything.
fn side() -> impl Strategy<Value = u32> {
    prop_oneof![0u32..16, 4090u32..4100, Just(70_000), any::<u32>()]
}

#[derive(Debug, Default)]
struct Outcomes {
    decoded: u64,
    refused: u64,
}

#[test]
fn random_frame_headers_and_data_never_panic_nor_allocate_beyond_the_frame_limits() {
    let (_, _, png, jpeg) = small_images();
    let out = RefCell::new(Outcomes::default());
    let start = Instant::now();
    let inputs = (
        (
            side(),
            side(),
            prop_oneof![0u32..64, 12_280u32..12_300, any::<u32>()],
            0u32..5,
        ),
        0u8..3,
        vec((any::<u16>(), any::<u8>()), 0..4),
        0usize..200,
        any::<bool>(),
    );
    runner(7)
        .run(
            &inputs,
            |((w, h, stride, format), kind, edits, raw_len, random)| {
                // Half the headers are the test image's (8×4 bgr8), with raw data of its size.
                let (frame, raw_len) = if random {
                    (header(w, h, stride, format), raw_len)
                } else {
                    (header(8, 4, 24, PixelFormat::Bgr8.code()), 96)
                };
                let (schema, format, mut data) = match kind {
                    0 => (encode::RAW_IMAGE, None, vec![0x5A; raw_len]),
                    1 => (encode::COMPRESSED_IMAGE, Some("png"), png.clone()),
                    _ => (encode::COMPRESSED_IMAGE, Some("jpeg"), jpeg.clone()),
                };
                for (at, byte) in edits {
                    if !data.is_empty() {
                        let i = usize::from(at) % data.len();
                        data[i] = byte;
                    }
                }
                let json = frame_json(&frame, format, &data);
                let m = RecordedMessage {
                    topic: "camera/frame",
                    schema_name: schema,
                    log_time_ns: 0,
                    publish_time_ns: 0,
                    index: 0,
                    data: &json,
                };
                let got = catch_unwind(AssertUnwindSafe(|| {
                    read::decode_frame(&m).map(|(header, pixels)| {
                        let mat =
                            frame_mat(&header, &pixels).expect("a decoded frame makes its Mat");
                        (header, mat.cols(), mat.rows())
                    })
                }));
                let Ok(got) = got else {
                    return Err(TestCaseError::fail(format!(
                        "panicked on {frame:?} {kind} {data:?}"
                    )));
                };
                if largest() > BOUND {
                    return Err(TestCaseError::fail(format!(
                        "an allocation of {} bytes for {frame:?}",
                        largest()
                    )));
                }
                let mut o = out.borrow_mut();
                match got {
                    Ok((header, cols, rows)) => {
                        assert_eq!(
                            (cols as u32, rows as u32),
                            (header.width_px, header.height_px)
                        );
                        o.decoded += 1;
                    }
                    Err(_) => o.refused += 1,
                }
                Ok(())
            },
        )
        .unwrap();
    let out = out.into_inner();
    println!(
        "{CASES} frame headers in {:.2} s: {out:?}; largest allocation {} bytes",
        start.elapsed().as_secs_f64(),
        largest()
    );
    assert_eq!(out.decoded + out.refused, u64::from(CASES));
    assert!(out.decoded > 0 && out.refused > 0, "{out:?}");
}
