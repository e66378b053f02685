//! How each message becomes an MCAP message: JSON with a JSON schema, Foxglove's
//! `foxglove.CompressedImage` (PNG or JPEG, [`encode_compressed_frame`]) or `foxglove.RawImage`
//! ([`encode_frame`]) for camera frames.
//!
//! Every JSON message holds the message's [`Stamp`] under `stamp`, every field of the message
//! (enum codes also by name, `<field>_name`), and `raw`: the message's bytes exactly as they
//! crossed shared memory, base64. The fields are for people and Foxglove; `raw` is what
//! `deftgrip replay` and the replay backends decode, so a replay sees bit for bit what the
//! process saw (a float printed as text and parsed back is not guaranteed to be the same bits).
//!
//! The schema of a message type is derived from the JSON of a prototype message, so the schema
//! and the messages cannot disagree.

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use bytemuck::Zeroable;
use serde_json::{Map, Value, json};
use shm_types::{
    ActuatorState, ArmCommand, ArmCommandKind, ArmMode, ArmState, BudgetViolation, CommandCause,
    DecisionChannel, DecisionKind, FrameHeader, GripCommand, GripDecision, GripMode, Health,
    Heartbeat, Message, Phase, PhaseEvent, PixelFormat, ProcessState, SafetyOrder, SafetyOrderKind,
    SafetyReason, SafetyState, SceneState, SlipState, Stamp, TactileSample, ViolationKind,
    VisionEvent, VisionEventKind, VisionIndexes, WorldTruth,
};

/// MCAP schema encoding of the JSON channels.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// MCAP message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema name of the camera channel when frames are stored as they crossed shared memory
/// (Foxglove's image panel shows it).
pub const RAW_IMAGE: &str = "foxglove.RawImage";
/// Schema name of the camera channel when frames are stored as PNG or JPEG.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";

/// A message type the recorder can write: its fields as JSON.
/// Its MCAP schema name is its iceoryx2 type name, [`Message::TYPE_NAME`].
pub trait Recordable: Message {
    /// Every field but the stamp, as JSON.
    fn fields(&self) -> Map<String, Value>;

    /// A message whose JSON shows every field with its JSON type (arrays not empty).
    fn prototype() -> Self {
        Self::zeroed()
    }
}

/// The stamp as JSON.
pub fn stamp_json(s: &Stamp) -> Value {
    json!({
        "seq": s.seq,
        "origin_ns": s.origin_ns,
        "publish_ns": s.publish_ns,
        "source": s.source,
        "epoch": s.epoch,
    })
}

/// The whole JSON message: stamp, fields, raw bytes.
pub fn message_json<T: Recordable>(msg: &T) -> Value {
    let mut map = Map::new();
    map.insert("stamp".into(), stamp_json(msg.stamp()));
    map.extend(msg.fields());
    map.insert(
        "raw".into(),
        Value::String(BASE64.encode(bytemuck::bytes_of(msg))),
    );
    Value::Object(map)
}

/// Serialises `msg` into `out` (cleared first).
pub fn encode<T: Recordable>(msg: &T, out: &mut Vec<u8>) {
    out.clear();
    // Writing a Value into a Vec cannot fail.
    let _ = serde_json::to_writer(&mut *out, &message_json(msg));
}

/// The JSON schema of `T`'s messages.
pub fn schema<T: Recordable>() -> Vec<u8> {
    let mut s = infer_schema(&message_json(&T::prototype()));
    if let Value::Object(m) = &mut s {
        m.insert("title".into(), Value::String(T::TYPE_NAME.into()));
        if let Some(Value::Object(props)) = m.get_mut("properties")
            && let Some(Value::Object(raw)) = props.get_mut("raw")
        {
            raw.insert("contentEncoding".into(), Value::String("base64".into()));
            raw.insert(
                "description".into(),
                Value::String(format!(
                    "the {} bytes of the message as it crossed shared memory",
                    size_of::<T>()
                )),
            );
        }
    }
    serde_json::to_vec(&s).unwrap_or_default()
}

/// A JSON schema that describes `v`: objects with their properties, arrays with the type of
/// their first item, integers and numbers told apart.
pub fn infer_schema(v: &Value) -> Value {
    match v {
        Value::Object(m) => {
            let props: Map<String, Value> = m
                .iter()
                .map(|(k, v)| (k.clone(), infer_schema(v)))
                .collect();
            json!({"type": "object", "properties": props})
        }
        Value::Array(a) => match a.first() {
            Some(first) => json!({"type": "array", "items": infer_schema(first)}),
            None => json!({"type": "array"}),
        },
        Value::Number(n) if n.is_f64() => json!({"type": "number"}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Null => json!({}),
    }
}

/// The name of enum code `code`, or `unknown(<code>)`.
fn name<E: TryFrom<u32> + core::fmt::Display>(code: u32) -> String {
    E::try_from(code).map_or_else(|_| format!("unknown({code})"), |e| e.to_string())
}

macro_rules! recordable {
    ($t:ty, |$m:ident| { $($k:literal : $v:expr),* $(,)? } $(, prototype = $proto:expr)?) => {
        impl Recordable for $t {
            fn fields(&self) -> Map<String, Value> {
                let $m = self;
                let mut map = Map::new();
                $( map.insert($k.into(), json!($v)); )*
                map
            }

            $(fn prototype() -> Self { $proto })?
        }
    };
}

recordable!(TactileSample, |m| {
    "n_tactels": m.n_tactels,
    "board_seq": m.board_seq,
    "force_n": m.forces(),
    "crc": m.crc,
}, prototype = {
    let mut s = TactileSample::zeroed();
    s.n_tactels = 1;
    s
});

recordable!(VisionIndexes, |m| {
    "frame_seq": m.frame_seq,
    "ifg": m.ifg,
    "l_diff_px": m.l_diff_px,
    "h_diff_px": m.h_diff_px,
    "overlap_px": m.overlap_px,
    "hand_area_px": m.hand_area_px,
    "object_area_px": m.object_area_px,
    "flags": m.flags,
    "hand_centroid_px": m.hand_centroid_px,
    "object_centroid_px": m.object_centroid_px,
    "object_bbox_px": m.object_bbox_px,
    "tracked_points": m.tracked_points,
});

recordable!(VisionEvent, |m| {
    "frame_seq": m.frame_seq,
    "kind": m.kind,
    "kind_name": name::<VisionEventKind>(m.kind),
    "index": m.index,
    "value": m.value,
    "threshold": m.threshold,
});

recordable!(SlipState, |m| {
    "sample_seq": m.sample_seq,
    "f_inf": m.f_inf,
    "beta": m.beta,
    "beta_sum": m.beta_sum,
    "desired_n": m.desired_n,
    "setpoint_n": m.setpoint_n,
    "flags": m.flags,
    "crc": m.crc,
});

recordable!(GripCommand, |m| {
    "mode": m.mode,
    "mode_name": name::<GripMode>(m.mode),
    "cause": m.cause,
    "cause_name": name::<CommandCause>(m.cause),
    "force_n": m.force_n,
    "position_rad": m.position_rad,
    "speed_rad_s": m.speed_rad_s,
    "crc": m.crc,
});

recordable!(ActuatorState, |m| {
    "command_seq": m.command_seq,
    "applied_ns": m.applied_ns,
    "position_rad": m.position_rad,
    "velocity_rad_s": m.velocity_rad_s,
    "force_n": m.force_n,
    "current_ma": m.current_ma,
    "mode": m.mode,
    "mode_name": name::<GripMode>(m.mode),
    "safety": m.safety,
    "safety_name": name::<SafetyState>(m.safety),
    "rejected": m.rejected,
    "hw_error": m.hw_error,
    "crc": m.crc,
});

recordable!(ArmCommand, |m| {
    "kind": m.kind,
    "kind_name": name::<ArmCommandKind>(m.kind),
    "segment": m.segment,
    "target": m.target,
    "speed_mm_s": m.speed_mm_s,
    "crc": m.crc,
});

recordable!(ArmState, |m| {
    "pose": m.pose,
    "velocity_mm_s": m.velocity_mm_s,
    "accel_mm_s2": m.accel_mm_s2,
    "segment": m.segment,
    "progress": m.progress,
    "mode": m.mode,
    "mode_name": name::<ArmMode>(m.mode),
    "crc": m.crc,
});

recordable!(PhaseEvent, |m| {
    "from": m.from,
    "from_name": name::<Phase>(m.from),
    "to": m.to,
    "to_name": name::<Phase>(m.to),
    "reason": m.reason,
    "attempt": m.attempt,
    "grip_n": m.grip_n,
});

recordable!(GripDecision, |m| {
    "attempt": m.attempt,
    "kind": m.kind,
    "kind_name": name::<DecisionKind>(m.kind),
    "channel": m.channel,
    "channel_name": name::<DecisionChannel>(m.channel),
    "evidence": m.evidence,
    "threshold": m.threshold,
    "from_n": m.from_n,
    "to_n": m.to_n,
    "floor_n": m.floor_n,
    "ceiling_n": m.ceiling_n,
    "stiffness_n_rad": m.stiffness_n_rad,
});

recordable!(Heartbeat, |m| {
    "loop_count": m.loop_count,
    "pid": m.pid,
    "state": m.state,
    "state_name": name::<ProcessState>(m.state),
});

recordable!(Health, |m| {
    "loop_count": m.loop_count,
    "deadline_misses": m.deadline_misses,
    "lateness_max_ns": m.lateness_max_ns,
    "lateness_p99_ns": m.lateness_p99_ns,
    "rejected": m.rejected,
    "seq_gaps": m.seq_gaps,
    "stage_ns": m.stage_ns,
    "cpu": m.cpu,
    "rt_priority": m.rt_priority,
    "rt_flags": m.rt_flags,
});

recordable!(BudgetViolation, |m| {
    "subject": m.subject,
    "kind": m.kind,
    "kind_name": name::<ViolationKind>(m.kind),
    "latency_ns": m.latency_ns,
    "budget_ns": m.budget_ns,
    "cause_seq": m.cause_seq,
});

recordable!(SafetyOrder, |m| {
    "order": m.order,
    "order_name": name::<SafetyOrderKind>(m.order),
    "cause_process": m.cause_process,
    "reason": m.reason,
    "reason_name": name::<SafetyReason>(m.reason),
    "crc": m.crc,
});

recordable!(WorldTruth, |m| {
    "flags": m.flags,
    "object_id": m.object_id,
    "force_n": m.force_n,
    "peak_force_n": m.peak_force_n,
    "slip_mm": m.slip_mm,
    "slip_speed_mm_s": m.slip_speed_mm_s,
    "rotation_rad": m.rotation_rad,
    "damage": m.damage,
    "object_pose": m.object_pose,
    "joints_rad": m.joints_rad,
});

recordable!(SceneState, |m| {
    "object_id": m.object_id,
    "flags": m.flags,
    "shape": m.shape,
    "texture": m.texture,
    "object_bgr": m.object_bgr,
    "object_pose": m.object_pose,
    "object_size_mm": m.object_size_mm,
    "rest_size_mm": m.rest_size_mm,
    "bulge_mm": m.bulge_mm,
    "fingers_mm": m.fingers_mm,
    "finger_width_mm": m.finger_width_mm,
    "palm_mm": m.palm_mm,
    "table_z_mm": m.table_z_mm,
    "camera": m.camera,
    "light_gain": m.light_gain,
    "noise_sigma": m.noise_sigma,
    "frame_seed": m.frame_seed,
    "texture_seed": m.texture_seed,
    "damage": m.damage,
});

/// The JSON schema of the camera channel: Foxglove's `foxglove.RawImage` (timestamp,
/// frame_id, width, height, encoding, step, data as base64) plus deftgrip's stamp, frame
/// index, exposure, drop counter and the raw frame header.
pub fn raw_image_schema() -> Vec<u8> {
    let s = json!({
        "title": RAW_IMAGE,
        "description": "A raw image",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
                },
                "description": "Timestamp of image (the frame's origin_ns, CLOCK_MONOTONIC)"
            },
            "frame_id": {"type": "string", "description": "Frame of reference for the image"},
            "width": {"type": "integer", "minimum": 0, "description": "Image width"},
            "height": {"type": "integer", "minimum": 0, "description": "Image height"},
            "encoding": {"type": "string", "description": "Encoding of the raw image data: rgb8, bgr8 or mono8"},
            "step": {"type": "integer", "minimum": 0, "description": "Byte length of a single row"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "Raw image data"},
            "stamp": infer_schema(&stamp_json(&Stamp::default())),
            "frame_index": {"type": "integer"},
            "exposure_us": {"type": "number"},
            "dropped": {"type": "integer"},
            "header_raw": {"type": "string", "contentEncoding": "base64", "description": "the 64 bytes of the FrameHeader"}
        }
    });
    serde_json::to_vec(&s).unwrap_or_default()
}

/// Foxglove's name for a pixel format code.
pub fn image_encoding(pixel_format: u32) -> &'static str {
    match PixelFormat::try_from(pixel_format) {
        Ok(PixelFormat::Bgr8) => "bgr8",
        Ok(PixelFormat::Rgb8) => "rgb8",
        Ok(PixelFormat::Mono8) => "mono8",
        Err(_) => "unknown",
    }
}

/// Serialises a camera frame as a `foxglove.RawImage` JSON message into `out` (cleared
/// first). The pixels are base64-encoded straight into `out`, without an intermediate string.
pub fn encode_frame(header: &FrameHeader, pixels: &[u8], out: &mut Vec<u8>) {
    out.clear();
    let origin = header.stamp.origin_ns;
    let head = json!({
        "timestamp": {"sec": origin / 1_000_000_000, "nsec": origin % 1_000_000_000},
        "frame_id": "camera",
        "width": header.width_px,
        "height": header.height_px,
        "encoding": image_encoding(header.pixel_format),
        "step": header.stride_bytes,
        "stamp": stamp_json(&header.stamp),
        "frame_index": header.frame_index,
        "exposure_us": header.exposure_us,
        "dropped": header.dropped,
        "header_raw": BASE64.encode(bytemuck::bytes_of(header)),
    });
    write_with_data(out, &head, pixels);
}

/// Writes the JSON object `head` into `out` with one more field, `data`: `bytes` in base64,
/// encoded straight into `out` (a frame's megabyte never goes through a `String`).
fn write_with_data(out: &mut Vec<u8>, head: &Value, bytes: &[u8]) {
    let _ = serde_json::to_writer(&mut *out, head);
    // Replace the closing brace with the data field.
    out.pop();
    out.extend_from_slice(b",\"data\":\"");
    let start = out.len();
    out.resize(
        start + base64::encoded_len(bytes.len(), true).unwrap_or(0),
        0,
    );
    let written = BASE64.encode_slice(bytes, &mut out[start..]).unwrap_or(0);
    out.truncate(start + written);
    out.extend_from_slice(b"\"}");
}

/// An image codec for camera frames, through OpenCV's imgcodecs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageCodec {
    /// Lossless PNG: decoding gives back every pixel bit for bit. `compression` is zlib's
    /// level, 0–9 (1 is fast and already takes out most of what 9 would on camera frames).
    Png {
        /// zlib level, 0–9.
        compression: u8,
    },
    /// Lossy JPEG (4:2:0 chroma, OpenCV's default), `quality` 1–100.
    Jpeg {
        /// JPEG quality, 1–100.
        quality: u8,
    },
}

impl ImageCodec {
    /// The `format` of a `foxglove.CompressedImage`: `png` or `jpeg`.
    pub fn format(self) -> &'static str {
        match self {
            ImageCodec::Png { .. } => "png",
            ImageCodec::Jpeg { .. } => "jpeg",
        }
    }

    /// The file extension OpenCV's `imencode` picks the codec by.
    fn extension(self) -> &'static str {
        match self {
            ImageCodec::Png { .. } => ".png",
            ImageCodec::Jpeg { .. } => ".jpg",
        }
    }

    /// OpenCV's `imencode` parameters.
    fn params(self) -> [i32; 2] {
        use opencv::imgcodecs::{IMWRITE_JPEG_QUALITY, IMWRITE_PNG_COMPRESSION};
        match self {
            ImageCodec::Png { compression } => {
                [IMWRITE_PNG_COMPRESSION, i32::from(compression.min(9))]
            }
            ImageCodec::Jpeg { quality } => {
                [IMWRITE_JPEG_QUALITY, i32::from(quality.clamp(1, 100))]
            }
        }
    }
}

/// Why a frame could not be compressed.
#[derive(Debug, thiserror::Error)]
pub enum FrameEncodeError {
    /// The header's pixel format is none deftgrip knows.
    #[error("frame {frame_index}: pixel format code {code} is not bgr8, rgb8 or mono8")]
    PixelFormat {
        /// The frame's index at its source.
        frame_index: u64,
        /// The header's `pixel_format`.
        code: u32,
    },
    /// The header's size does not fit the pixels.
    #[error(
        "frame {frame_index}: {len} bytes of pixels, but {width}×{height} {format} with a stride of {stride} bytes needs {need}"
    )]
    Size {
        /// The frame's index at its source.
        frame_index: u64,
        /// Bytes given.
        len: usize,
        /// Bytes the header asks for.
        need: usize,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// Stride, bytes.
        stride: u32,
        /// Pixel format name.
        format: &'static str,
    },
    /// OpenCV refused the image.
    #[error("frame {frame_index}: OpenCV could not encode it as {format}: {what}")]
    Codec {
        /// The frame's index at its source.
        frame_index: u64,
        /// `png` or `jpeg`.
        format: &'static str,
        /// OpenCV's message.
        what: String,
    },
}

/// Reusable buffers of [`compress_frame`]: once they have grown to a frame's size, encoding
/// allocates nothing more. One per encoding thread.
#[derive(Default)]
pub struct FrameScratch {
    /// Rows packed (a padded stride) or swapped to BGR (an rgb8 frame).
    packed: Vec<u8>,
    /// OpenCV's output.
    encoded: opencv::core::Vector<u8>,
    /// OpenCV's parameters.
    params: opencv::core::Vector<i32>,
}

impl core::fmt::Debug for FrameScratch {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FrameScratch")
            .field("packed", &self.packed.len())
            .field("encoded", &self.encoded.len())
            .finish()
    }
}

/// Compresses the pixels of one camera frame (`header`'s width, height, stride and pixel
/// format; `pixels` as they crossed shared memory) as a PNG or JPEG file, in memory, with
/// OpenCV's `imencode`; returns the file's bytes (borrowed from `scratch`).
///
/// bgr8 and mono8 frames are encoded as they are; an rgb8 frame is swapped to OpenCV's BGR
/// first, so every decoder (Foxglove's, [`crate::read::decompress_frame`]) sees its true
/// colours. Row padding (a stride above width × bytes per pixel) is not stored.
pub fn compress_frame<'s>(
    header: &FrameHeader,
    pixels: &[u8],
    codec: ImageCodec,
    scratch: &'s mut FrameScratch,
) -> Result<&'s [u8], FrameEncodeError> {
    use opencv::core::{Mat, Vec3b};
    let frame_index = header.frame_index;
    let format =
        PixelFormat::try_from(header.pixel_format).map_err(|_| FrameEncodeError::PixelFormat {
            frame_index,
            code: header.pixel_format,
        })?;
    let (w, h) = (header.width_px as usize, header.height_px as usize);
    let bpp = format.bytes_per_pixel() as usize;
    let row = w * bpp;
    let stride = header.stride_bytes as usize;
    let need = stride * h;
    if w == 0 || h == 0 || stride < row || pixels.len() < need {
        return Err(FrameEncodeError::Size {
            frame_index,
            len: pixels.len(),
            need,
            width: header.width_px,
            height: header.height_px,
            stride: header.stride_bytes,
            format: image_encoding(header.pixel_format),
        });
    }
    let codec_err = |e: opencv::Error| FrameEncodeError::Codec {
        frame_index,
        format: codec.format(),
        what: e.message,
    };
    let packed: &[u8] = if stride == row && format != PixelFormat::Rgb8 {
        &pixels[..need]
    } else {
        scratch.packed.resize(row * h, 0);
        for (dst, src) in scratch
            .packed
            .chunks_exact_mut(row)
            .zip(pixels.chunks(stride))
        {
            dst.copy_from_slice(&src[..row]);
            if format == PixelFormat::Rgb8 {
                for px in dst.chunks_exact_mut(3) {
                    px.swap(0, 2);
                }
            }
        }
        &scratch.packed
    };
    let mat = match format {
        PixelFormat::Mono8 => Mat::new_rows_cols_with_bytes::<u8>(h as i32, w as i32, packed),
        PixelFormat::Bgr8 | PixelFormat::Rgb8 => {
            Mat::new_rows_cols_with_bytes::<Vec3b>(h as i32, w as i32, packed)
        }
    }
    .map_err(codec_err)?;
    scratch.params.clear();
    for p in codec.params() {
        scratch.params.push(p);
    }
    scratch.encoded.clear();
    let ok = opencv::imgcodecs::imencode(
        codec.extension(),
        &mat,
        &mut scratch.encoded,
        &scratch.params,
    )
    .map_err(codec_err)?;
    if !ok || scratch.encoded.is_empty() {
        return Err(FrameEncodeError::Codec {
            frame_index,
            format: codec.format(),
            what: "imencode wrote nothing".into(),
        });
    }
    Ok(scratch.encoded.as_slice())
}

/// The JSON schema of the camera channel with compressed frames: Foxglove's
/// `foxglove.CompressedImage` (timestamp, frame_id, data as base64, format) plus deftgrip's
/// stamp, the frame's size and pixel format, frame index, exposure, drop counter and the raw
/// frame header (from which a reader lays the decoded pixels out as they crossed shared
/// memory).
pub fn compressed_image_schema() -> Vec<u8> {
    let s = json!({
        "title": COMPRESSED_IMAGE,
        "description": "A compressed image",
        "type": "object",
        "properties": {
            "timestamp": {
                "type": "object",
                "title": "time",
                "properties": {
                    "sec": {"type": "integer", "minimum": 0},
                    "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}
                },
                "description": "Timestamp of image (the frame's origin_ns, CLOCK_MONOTONIC)"
            },
            "frame_id": {"type": "string", "description": "Frame of reference for the image"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
            "format": {"type": "string", "description": "Image format: png or jpeg"},
            "width": {"type": "integer", "minimum": 0, "description": "Image width"},
            "height": {"type": "integer", "minimum": 0, "description": "Image height"},
            "encoding": {"type": "string", "description": "Pixel format of the frame before compression: rgb8, bgr8 or mono8"},
            "stamp": infer_schema(&stamp_json(&Stamp::default())),
            "frame_index": {"type": "integer"},
            "exposure_us": {"type": "number"},
            "dropped": {"type": "integer"},
            "header_raw": {"type": "string", "contentEncoding": "base64", "description": "the 64 bytes of the FrameHeader"}
        }
    });
    serde_json::to_vec(&s).unwrap_or_default()
}

/// Serialises a camera frame as a `foxglove.CompressedImage` JSON message into `out`
/// (cleared first): the pixels compressed by [`compress_frame`] with `codec` (PNG or JPEG
/// through OpenCV's imgcodecs), base64-encoded straight into `out`, beside the frame's stamp,
/// size, pixel format and raw header ([`compressed_image_schema`]).
///
/// This is the one encoder of frames for Foxglove: the recorder writes its output into MCAP
/// files, and a live view can send the same bytes as a JSON message of a
/// `foxglove.CompressedImage` channel. `scratch` keeps the buffers from one frame to the next.
/// On the 2-core development VM a 320×256 bgr8 frame of the simulated cell takes 0.3–0.5 ms as
/// JPEG (quality 90, about 10 KB) and 6–8 ms as PNG (level 1, about 130 KB: its sensor noise
/// does not compress), so call it off any loop that must not wait (the recorder runs it on a
/// thread of its own). Returns the size of the PNG or JPEG data, bytes (before base64).
pub fn encode_compressed_frame(
    header: &FrameHeader,
    pixels: &[u8],
    codec: ImageCodec,
    scratch: &mut FrameScratch,
    out: &mut Vec<u8>,
) -> Result<usize, FrameEncodeError> {
    let data = compress_frame(header, pixels, codec, scratch)?;
    out.clear();
    let origin = header.stamp.origin_ns;
    let head = json!({
        "timestamp": {"sec": origin / 1_000_000_000, "nsec": origin % 1_000_000_000},
        "frame_id": "camera",
        "format": codec.format(),
        "width": header.width_px,
        "height": header.height_px,
        "encoding": image_encoding(header.pixel_format),
        "stamp": stamp_json(&header.stamp),
        "frame_index": header.frame_index,
        "exposure_us": header.exposure_us,
        "dropped": header.dropped,
        "header_raw": BASE64.encode(bytemuck::bytes_of(header)),
    });
    write_with_data(out, &head, data);
    Ok(data.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tactile_sample_round_trips_through_its_raw_field_bit_for_bit() {
        let mut s = TactileSample::zeroed();
        s.stamp = Stamp {
            seq: 9,
            origin_ns: 123,
            publish_ns: 456,
            source: 4,
            epoch: 77,
        };
        s.n_tactels = 2;
        s.force_n[..2].copy_from_slice(&[0.1, f32::from_bits(0x3f80_0001)]);
        let mut out = Vec::new();
        encode(&s, &mut out);
        let v: Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(v["stamp"]["seq"], 9);
        assert_eq!(v["n_tactels"], 2);
        assert_eq!(v["force_n"].as_array().unwrap().len(), 2);
        let raw = BASE64.decode(v["raw"].as_str().unwrap()).unwrap();
        let back: TactileSample = bytemuck::pod_read_unaligned(&raw);
        assert_eq!(back.force_n[1].to_bits(), 0x3f80_0001);
        assert_eq!(back, s);
    }

    #[test]
    fn the_schema_names_every_field_of_the_message_with_its_type() {
        let s: Value = serde_json::from_slice(&schema::<PhaseEvent>()).unwrap();
        assert_eq!(s["title"], "deftgrip.PhaseEvent.v1");
        let p = &s["properties"];
        assert_eq!(p["stamp"]["properties"]["origin_ns"]["type"], "integer");
        assert_eq!(p["grip_n"]["type"], "number");
        assert_eq!(p["to_name"]["type"], "string");
        assert_eq!(p["raw"]["contentEncoding"], "base64");
        let t: Value = serde_json::from_slice(&schema::<TactileSample>()).unwrap();
        assert_eq!(t["properties"]["force_n"]["items"]["type"], "number");
    }

    #[test]
    fn a_frame_is_a_raw_image_whose_data_decodes_to_the_pixels() {
        let header = FrameHeader {
            width_px: 2,
            height_px: 1,
            stride_bytes: 6,
            pixel_format: PixelFormat::Bgr8.code(),
            ..FrameHeader::default()
        };
        let pixels = [1u8, 2, 3, 250, 251, 252];
        let mut out = Vec::new();
        encode_frame(&header, &pixels, &mut out);
        let v: Value = serde_json::from_slice(&out).unwrap();
        assert_eq!(v["encoding"], "bgr8");
        assert_eq!(v["step"], 6);
        assert_eq!(
            BASE64.decode(v["data"].as_str().unwrap()).unwrap(),
            pixels.to_vec()
        );
    }

    /// A frame with a gradient and noise, as a camera gives: `(header, pixels)`.
    fn frame(width: u32, height: u32, stride: u32, format: PixelFormat) -> (FrameHeader, Vec<u8>) {
        let header = FrameHeader {
            stamp: Stamp {
                seq: 7,
                origin_ns: 3_000_000_123,
                publish_ns: 3_000_500_000,
                source: 2,
                epoch: 99,
            },
            frame_index: 41,
            width_px: width,
            height_px: height,
            stride_bytes: stride,
            pixel_format: format.code(),
            exposure_us: 12.5,
            dropped: 3,
        };
        let bpp = format.bytes_per_pixel() as usize;
        let mut pixels = vec![0u8; stride as usize * height as usize];
        let mut seed = 0x2545_f491_u32;
        for y in 0..height as usize {
            for x in 0..width as usize {
                for c in 0..bpp {
                    seed ^= seed << 13;
                    seed ^= seed >> 17;
                    seed ^= seed << 5;
                    let v = ((x + y) / 4 + c * 40) as u32 + (seed % 9);
                    pixels[y * stride as usize + x * bpp + c] = v.min(255) as u8;
                }
            }
        }
        (header, pixels)
    }

    fn decoded(out: &[u8]) -> (FrameHeader, Vec<u8>, Value) {
        let v: Value = serde_json::from_slice(out).unwrap();
        let m = crate::read::RecordedMessage {
            topic: "camera/frame",
            schema_name: COMPRESSED_IMAGE,
            log_time_ns: 0,
            publish_time_ns: 0,
            index: 0,
            data: out,
        };
        let (h, p) = crate::read::decode_frame(&m).unwrap();
        (h, p, v)
    }

    #[test]
    fn a_png_frame_decodes_to_the_same_pixels_bit_for_bit_in_every_pixel_format() {
        for (format, stride_pad) in [
            (PixelFormat::Bgr8, 0),
            (PixelFormat::Rgb8, 0),
            (PixelFormat::Mono8, 0),
            (PixelFormat::Bgr8, 8),
            (PixelFormat::Rgb8, 4),
            (PixelFormat::Mono8, 3),
        ] {
            let (w, h) = (64, 40);
            let stride = w * format.bytes_per_pixel() + stride_pad;
            let (header, mut pixels) = frame(w, h, stride, format);
            // Padding carries nothing: a reader gets zeros there.
            for row in pixels.chunks_exact_mut(stride as usize) {
                row[(w * format.bytes_per_pixel()) as usize..].fill(0);
            }
            let mut scratch = FrameScratch::default();
            let mut out = Vec::new();
            encode_compressed_frame(
                &header,
                &pixels,
                ImageCodec::Png { compression: 1 },
                &mut scratch,
                &mut out,
            )
            .unwrap();
            let (h2, p2, v) = decoded(&out);
            assert_eq!(h2, header, "{format:?}");
            assert_eq!(p2, pixels, "{format:?} with {stride_pad} bytes of padding");
            assert_eq!(v["format"], "png");
            assert_eq!(v["width"], 64);
            assert_eq!(v["height"], 40);
            assert_eq!(v["stamp"]["seq"], 7);
            assert_eq!(v["timestamp"]["sec"], 3);
            assert_eq!(v["timestamp"]["nsec"], 123);
            let data = BASE64.decode(v["data"].as_str().unwrap()).unwrap();
            assert_eq!(&data[1..4], b"PNG");
        }
    }

    #[test]
    fn an_rgb8_frame_is_stored_with_its_true_colours() {
        // A pure red rgb8 frame must decode through OpenCV (BGR) as red: B 0, G 0, R 255.
        let header = FrameHeader {
            width_px: 4,
            height_px: 2,
            stride_bytes: 12,
            pixel_format: PixelFormat::Rgb8.code(),
            ..FrameHeader::default()
        };
        let pixels: Vec<u8> = [255u8, 0, 0].repeat(8);
        let mut scratch = FrameScratch::default();
        let png = compress_frame(
            &header,
            &pixels,
            ImageCodec::Png { compression: 1 },
            &mut scratch,
        )
        .unwrap()
        .to_vec();
        let buf = opencv::core::Vector::<u8>::from_slice(&png);
        let m = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_COLOR).unwrap();
        use opencv::prelude::*;
        assert_eq!(&m.data_bytes().unwrap()[..3], &[0, 0, 255]);
    }

    #[test]
    fn a_jpeg_frame_decodes_to_its_size_and_close_to_its_pixels() {
        let (header, pixels) = frame(320, 256, 960, PixelFormat::Bgr8);
        let mut scratch = FrameScratch::default();
        let mut out = Vec::new();
        encode_compressed_frame(
            &header,
            &pixels,
            ImageCodec::Jpeg { quality: 90 },
            &mut scratch,
            &mut out,
        )
        .unwrap();
        let (h2, p2, v) = decoded(&out);
        assert_eq!(v["format"], "jpeg");
        assert_eq!((h2.width_px, h2.height_px), (320, 256));
        assert_eq!(p2.len(), pixels.len());
        let mean_err = p2
            .iter()
            .zip(&pixels)
            .map(|(a, b)| f64::from(a.abs_diff(*b)))
            .sum::<f64>()
            / pixels.len() as f64;
        assert!(mean_err < 6.0, "mean error {mean_err} grey levels");
        assert!(
            out.len() < pixels.len() / 2,
            "{} bytes of JSON for {} bytes of pixels",
            out.len(),
            pixels.len()
        );
    }

    #[test]
    fn a_frame_the_header_does_not_fit_is_refused_with_its_sizes() {
        let (header, pixels) = frame(16, 8, 48, PixelFormat::Bgr8);
        let mut scratch = FrameScratch::default();
        let e = compress_frame(
            &header,
            &pixels[..100],
            ImageCodec::Png { compression: 1 },
            &mut scratch,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "frame 41: 100 bytes of pixels, but 16×8 bgr8 with a stride of 48 bytes needs 384"
        );
        let bad = FrameHeader {
            pixel_format: 9,
            ..header
        };
        let e = compress_frame(
            &bad,
            &pixels,
            ImageCodec::Jpeg { quality: 80 },
            &mut scratch,
        )
        .unwrap_err();
        assert_eq!(
            e.to_string(),
            "frame 41: pixel format code 9 is not bgr8, rgb8 or mono8"
        );
    }

    #[test]
    fn a_compressed_frame_whose_data_is_not_its_header_is_refused() {
        let (header, pixels) = frame(16, 8, 48, PixelFormat::Bgr8);
        let mut scratch = FrameScratch::default();
        let png = compress_frame(
            &header,
            &pixels,
            ImageCodec::Png { compression: 1 },
            &mut scratch,
        )
        .unwrap()
        .to_vec();
        let wider = FrameHeader {
            width_px: 20,
            stride_bytes: 60,
            ..header
        };
        let e = crate::read::decompress_frame(&wider, "png", &png).unwrap_err();
        assert_eq!(
            e.to_string(),
            "the png image is 16×8 with 3 channel(s); the frame header says 20×8 bgr8"
        );
        let e = crate::read::decompress_frame(&header, "webp", &png).unwrap_err();
        assert_eq!(e.to_string(), "format \"webp\" is not png or jpeg");
        assert!(crate::read::decompress_frame(&header, "png", &png[..20]).is_err());
    }
}
