//! What the reader's hostile-input tests share: an allocator that remembers the largest single
//! request, MCAP records built byte by byte (so that their lengths can lie), and a small real
//! recording written by [`recording::writer::Recording`].

#![allow(dead_code, unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::Path;

use recording::writer::{ChannelDef, Recording, WriterOptions};
use shm_types::{FrameHeader, PixelFormat, Stamp, TactileSample};

/// The system allocator, counting the largest single request (alloc, zeroed alloc or the new
/// size of a realloc) of each thread since the thread's last [`Largest::reset`]: the tests of a
/// binary run in parallel threads, and one test's deliberate large buffer is not another's.
#[derive(Debug)]
pub struct Largest;

thread_local! {
    // A const-initialised Cell: reading it never allocates, and it is never destroyed.
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
}

impl Largest {
    /// A counter at zero.
    pub const fn new() -> Self {
        Largest
    }

    /// The largest single request of this thread so far, bytes.
    pub fn get(&self) -> usize {
        LARGEST.with(Cell::get)
    }

    /// Starts counting again on this thread.
    pub fn reset(&self) {
        LARGEST.with(|l| l.set(0));
    }
}

// SAFETY: every method forwards to `System` with the caller's own arguments, so `System`'s
// guarantees are the allocator's; the counter is a thread-local cell and never touches the
// memory.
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

/// MCAP opcodes (MCAP specification, "Records").
pub mod op {
    pub const HEADER: u8 = 0x01;
    pub const FOOTER: u8 = 0x02;
    pub const SCHEMA: u8 = 0x03;
    pub const CHANNEL: u8 = 0x04;
    pub const MESSAGE: u8 = 0x05;
    pub const CHUNK: u8 = 0x06;
    pub const ATTACHMENT: u8 = 0x09;
    pub const METADATA: u8 = 0x0C;
    pub const DATA_END: u8 = 0x0F;
}

/// A record `[opcode][length u64][body]` whose declared length is `len`, whatever the body.
pub fn record_declaring(opcode: u8, len: u64, body: &[u8]) -> Vec<u8> {
    let mut r = vec![opcode];
    r.extend_from_slice(&len.to_le_bytes());
    r.extend_from_slice(body);
    r
}

/// A record with its true length.
pub fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    record_declaring(opcode, body.len() as u64, body)
}

/// An MCAP string: u32 length, bytes.
pub fn string(s: &[u8]) -> Vec<u8> {
    let mut v = (s.len() as u32).to_le_bytes().to_vec();
    v.extend_from_slice(s);
    v
}

/// The magic and a header record, as every file starts.
pub fn file_start() -> Vec<u8> {
    let mut f = mcap::MAGIC.to_vec();
    let mut header = string(b"");
    header.extend(string(b"crafted"));
    f.extend(record(op::HEADER, &header));
    f
}

/// A schema record (JSON encoding).
pub fn schema(id: u16, name: &str, data: &[u8]) -> Vec<u8> {
    let mut b = id.to_le_bytes().to_vec();
    b.extend(string(name.as_bytes()));
    b.extend(string(b"jsonschema"));
    b.extend((data.len() as u32).to_le_bytes());
    b.extend_from_slice(data);
    record(op::SCHEMA, &b)
}

/// A channel record (JSON messages, no metadata).
pub fn channel(id: u16, schema_id: u16, topic: &str) -> Vec<u8> {
    let mut b = id.to_le_bytes().to_vec();
    b.extend(schema_id.to_le_bytes());
    b.extend(string(topic.as_bytes()));
    b.extend(string(b"json"));
    b.extend(0u32.to_le_bytes());
    record(op::CHANNEL, &b)
}

/// A message record.
pub fn message(channel_id: u16, seq: u32, time_ns: u64, data: &[u8]) -> Vec<u8> {
    let mut b = channel_id.to_le_bytes().to_vec();
    b.extend(seq.to_le_bytes());
    b.extend(time_ns.to_le_bytes());
    b.extend(time_ns.to_le_bytes());
    b.extend_from_slice(data);
    record(op::MESSAGE, &b)
}

/// A chunk record holding `data` (already compressed with `compression`), declaring
/// `uncompressed_size` and a zero CRC (no check).
pub fn chunk(compression: &str, uncompressed_size: u64, data: &[u8]) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend(0u64.to_le_bytes());
    b.extend(0u64.to_le_bytes());
    b.extend(uncompressed_size.to_le_bytes());
    b.extend(0u32.to_le_bytes());
    b.extend(string(compression.as_bytes()));
    b.extend((data.len() as u64).to_le_bytes());
    b.extend_from_slice(data);
    record(op::CHUNK, &b)
}

/// The start of a chunk as the `mcap` writer leaves it until the chunk is finished: the
/// length, the sizes and the CRC still its placeholder u64::MAX (u32::MAX for the CRC), then
/// the records written so far (`data`, uncompressed).
pub fn unfinished_chunk(data: &[u8]) -> Vec<u8> {
    let mut r = vec![op::CHUNK];
    r.extend(u64::MAX.to_le_bytes());
    r.extend(0u64.to_le_bytes());
    r.extend(0u64.to_le_bytes());
    r.extend(u64::MAX.to_le_bytes());
    r.extend(u32::MAX.to_le_bytes());
    r.extend(string(b""));
    r.extend(u64::MAX.to_le_bytes());
    r.extend_from_slice(data);
    r
}

/// The end of a closed file: a footer record with no summary section, then the magic.
pub fn file_end() -> Vec<u8> {
    let mut f = record(op::FOOTER, &[0u8; 20]);
    f.extend_from_slice(mcap::MAGIC);
    f
}

/// A zstd frame that stores `content` in one raw block (RFC 8878 §3.1.1: a single-segment
/// frame with a 1-byte content size, then a last raw block), declaring `content_size`.
pub fn zstd_raw_frame(content: &[u8], content_size: u8) -> Vec<u8> {
    assert!(content.len() < 256, "one-byte content sizes only");
    let mut f = vec![0x28, 0xB5, 0x2F, 0xFD];
    // Frame header descriptor: Single_Segment_Flag (bit 5), FCS field of 1 byte (flag 0).
    f.push(0x20);
    f.push(content_size);
    // Block header: Last_Block = 1, Block_Type = Raw (0), Block_Size = len.
    let header = ((content.len() as u32) << 3) | 1;
    f.extend_from_slice(&header.to_le_bytes()[..3]);
    f.extend_from_slice(content);
    f
}

/// A tactile sample with a recognisable force per sequence number.
pub fn sample(seq: u64) -> TactileSample {
    let mut s = <TactileSample as bytemuck::Zeroable>::zeroed();
    s.stamp = Stamp {
        seq,
        origin_ns: 1_000_000 * seq,
        publish_ns: 1_000_000 * seq + 10,
        ..Stamp::default()
    };
    s.n_tactels = 2;
    s.force_n[0] = seq as f32 * 0.5;
    s
}

/// A small real recording in `dir` as the recorder writes it: tactile samples and 8×4 camera
/// frames (raw, PNG and JPEG), in chunks of `chunk_bytes`, zstd or not, closed cleanly.
pub fn small_recording(dir: &Path, zstd: bool, chunk_bytes: u64) -> std::path::PathBuf {
    use recording::encode::{self, FrameScratch, ImageCodec};
    let channels = vec![
        ChannelDef {
            topic: "tactile/sample".into(),
            schema_name: "deftgrip.TactileSample.v1".into(),
            schema: encode::schema::<TactileSample>(),
        },
        ChannelDef {
            topic: "camera/frame".into(),
            schema_name: encode::RAW_IMAGE.into(),
            schema: encode::raw_image_schema(),
        },
        ChannelDef {
            topic: "camera/compressed".into(),
            schema_name: encode::COMPRESSED_IMAGE.into(),
            schema: encode::compressed_image_schema(),
        },
    ];
    let options = WriterOptions {
        dir: dir.to_path_buf(),
        name: if zstd { "zstd" } else { "plain" }.into(),
        chunk_bytes,
        zstd,
        max_bytes: 0,
        max_duration_ns: 0,
    };
    let mut rec = Recording::new(
        options,
        channels,
        [("graph".to_string(), "fuzz".to_string())].into(),
        b"[graph]\nname = \"fuzz\"\n".to_vec(),
    );
    let path = rec.open(0).expect("open").to_path_buf();
    let mut buf = Vec::new();
    let mut scratch = FrameScratch::default();
    for seq in 1..=12u64 {
        encode::encode(&sample(seq), &mut buf);
        rec.write(0, seq, seq * 1_000_000, 0, &buf).expect("write");
        if seq % 4 == 0 {
            let (w, h) = (8u32, 4u32);
            let header = FrameHeader {
                stamp: Stamp {
                    seq: seq / 4,
                    origin_ns: seq * 1_000_000,
                    ..Stamp::default()
                },
                frame_index: seq / 4,
                width_px: w,
                height_px: h,
                stride_bytes: w * 3,
                pixel_format: PixelFormat::Bgr8.code(),
                ..FrameHeader::default()
            };
            let pixels: Vec<u8> = (0..w * h * 3).map(|i| (u64::from(i) * seq) as u8).collect();
            encode::encode_frame(&header, &pixels, &mut buf);
            rec.write(1, seq / 4, seq * 1_000_000, 0, &buf)
                .expect("write frame");
            let codec = if seq == 8 {
                ImageCodec::Jpeg { quality: 90 }
            } else {
                ImageCodec::Png { compression: 1 }
            };
            encode::encode_compressed_frame(&header, &pixels, codec, &mut scratch, &mut buf)
                .expect("compress");
            rec.write(2, seq / 4, seq * 1_000_000, 0, &buf)
                .expect("write compressed frame");
        }
    }
    rec.close(&Default::default()).expect("close");
    path
}
