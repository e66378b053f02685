//! Reading recordings back: every message in file order, the metadata and the attachments,
//! and the exact deftgrip message from a JSON message's `raw` field.
//!
//! The reader is linear and does not need the summary section, so a file cut off by SIGKILL
//! (no summary, no footer, maybe half a chunk at the end) is read up to its last complete
//! chunk; where it stopped is reported, not raised.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use mcap::sans_io::LinearReaderOptions;
use shm_types::{FrameHeader, PixelFormat};

use crate::encode::Recordable;

/// Why a recording could not be read or a message decoded.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is no MCAP file at all (not even its start is readable).
    #[error("{path}: not an MCAP recording: {what}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the MCAP reader said.
        what: String,
    },
    /// A message is not what its channel's schema says.
    #[error("{topic} message {index}: {what}")]
    Decode {
        /// Its topic.
        topic: String,
        /// Its position in the file, from 0.
        index: u64,
        /// What is wrong.
        what: String,
    },
}

/// One message as read from a file.
#[derive(Debug, Clone)]
pub struct RecordedMessage<'a> {
    /// Its topic.
    pub topic: &'a str,
    /// Its schema name.
    pub schema_name: &'a str,
    /// Receive time (CLOCK_MONOTONIC) in the recorder.
    pub log_time_ns: u64,
    /// The publisher's publish time.
    pub publish_time_ns: u64,
    /// Position in the file, from 0.
    pub index: u64,
    /// The JSON message.
    pub data: &'a [u8],
}

/// What a file held besides its messages, and how far it could be read.
#[derive(Debug, Clone, Default)]
pub struct FileInfo {
    /// The file.
    pub path: PathBuf,
    /// Messages read.
    pub messages: u64,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Schema name and encoding per topic.
    pub schemas: BTreeMap<String, (String, String)>,
    /// Metadata records by name (the last one of each name).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Attachments by name.
    pub attachments: BTreeMap<String, Vec<u8>>,
    /// `true` when the summary section and footer were there (a cleanly closed file).
    pub complete: bool,
    /// Where reading stopped early (a cut-off file), with the reader's reason.
    pub stopped: Option<String>,
}

/// Reads `path` message by message, calling `each` for every message in file order; returns
/// what else the file held. A cut-off end stops the reading and is reported in
/// [`FileInfo::stopped`]; an error of `each` stops it and is returned.
pub fn read_file<E>(
    path: &Path,
    mut each: impl FnMut(&RecordedMessage<'_>) -> Result<(), E>,
) -> Result<Result<FileInfo, E>, ReadError> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    if bytes.len() < mcap::MAGIC.len() || &bytes[..mcap::MAGIC.len()] != mcap::MAGIC {
        return Err(ReadError::NotMcap {
            path: path.to_path_buf(),
            what: "it does not start with the MCAP magic bytes".into(),
        });
    }
    let mut info = FileInfo {
        path: path.to_path_buf(),
        complete: bytes.ends_with(mcap::MAGIC) && bytes.len() >= 2 * mcap::MAGIC.len(),
        ..FileInfo::default()
    };
    // Metadata and attachments are records outside the chunks.
    let linear = mcap::read::LinearReader::new_with_options(
        &bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .map_err(|e| ReadError::NotMcap {
        path: path.to_path_buf(),
        what: e.to_string(),
    })?;
    for record in linear {
        match record {
            Ok(mcap::records::Record::Metadata(m)) => {
                info.metadata.insert(m.name, m.metadata);
            }
            Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                info.attachments.insert(header.name, data.into_owned());
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let reader = mcap::io::MessageReader::new_with_options(
        &bytes[..],
        LinearReaderOptions::default().with_skip_end_magic(true),
    );
    for (index, message) in reader.enumerate() {
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                info.stopped = Some(e.to_string());
                break;
            }
        };
        let topic = message.channel.topic.as_str();
        let (schema_name, schema_encoding) = message
            .channel
            .schema
            .as_ref()
            .map_or(("", ""), |s| (s.name.as_str(), s.encoding.as_str()));
        if !info.schemas.contains_key(topic) {
            info.schemas.insert(
                topic.to_string(),
                (schema_name.to_string(), schema_encoding.to_string()),
            );
        }
        *info.per_topic.entry(topic.to_string()).or_insert(0) += 1;
        info.messages += 1;
        let recorded = RecordedMessage {
            topic,
            schema_name,
            log_time_ns: message.log_time,
            publish_time_ns: message.publish_time,
            index: index as u64,
            data: &message.data,
        };
        if let Err(e) = each(&recorded) {
            return Ok(Err(e));
        }
    }
    Ok(Ok(info))
}

/// The recordings in `inputs`: files as given, folders as every `*.mcap` in them, by name.
pub fn expand(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, ReadError> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let mut found: Vec<PathBuf> = std::fs::read_dir(p)
                .map_err(|source| ReadError::Io {
                    path: p.clone(),
                    source,
                })?
                .flatten()
                .map(|e| e.path())
                .filter(|f| f.extension().is_some_and(|x| x == "mcap"))
                .collect();
            found.sort();
            files.extend(found);
        } else {
            files.push(p.clone());
        }
    }
    Ok(files)
}

fn field<'v>(
    v: &'v serde_json::Value,
    key: &str,
    m: &RecordedMessage<'_>,
) -> Result<&'v str, ReadError> {
    v.get(key)
        .and_then(serde_json::Value::as_str)
        .ok_or_else(|| ReadError::Decode {
            topic: m.topic.to_string(),
            index: m.index,
            what: format!("no \"{key}\" string field (a deftgrip recording has one)"),
        })
}

fn decode_base64(s: &str, m: &RecordedMessage<'_>, key: &str) -> Result<Vec<u8>, ReadError> {
    BASE64.decode(s).map_err(|e| ReadError::Decode {
        topic: m.topic.to_string(),
        index: m.index,
        what: format!("\"{key}\" is not base64: {e}"),
    })
}

fn parse_json(m: &RecordedMessage<'_>) -> Result<serde_json::Value, ReadError> {
    serde_json::from_slice(m.data).map_err(|e| ReadError::Decode {
        topic: m.topic.to_string(),
        index: m.index,
        what: format!("not JSON: {e}"),
    })
}

/// The deftgrip message `T` of a recorded JSON message, bit for bit, from its `raw` field.
pub fn decode<T: Recordable>(m: &RecordedMessage<'_>) -> Result<T, ReadError> {
    if m.schema_name != T::TYPE_NAME {
        return Err(ReadError::Decode {
            topic: m.topic.to_string(),
            index: m.index,
            what: format!("schema is \"{}\", not {}", m.schema_name, T::TYPE_NAME),
        });
    }
    let v = parse_json(m)?;
    let raw = decode_base64(field(&v, "raw", m)?, m, "raw")?;
    if raw.len() != size_of::<T>() {
        return Err(ReadError::Decode {
            topic: m.topic.to_string(),
            index: m.index,
            what: format!(
                "\"raw\" has {} bytes; a {} has {}",
                raw.len(),
                T::TYPE_NAME,
                size_of::<T>()
            ),
        });
    }
    Ok(bytemuck::pod_read_unaligned(&raw))
}

/// The frame header and pixels of a recorded camera message, as they crossed shared memory:
/// a `foxglove.RawImage` (the pixels as stored) or a `foxglove.CompressedImage` (PNG or JPEG,
/// decoded by [`decompress_frame`] and laid out with the recorded header's stride). A PNG
/// frame comes back bit for bit; a JPEG one with JPEG's losses.
pub fn decode_frame(m: &RecordedMessage<'_>) -> Result<(FrameHeader, Vec<u8>), ReadError> {
    let compressed = match m.schema_name {
        crate::encode::RAW_IMAGE => false,
        crate::encode::COMPRESSED_IMAGE => true,
        other => {
            return Err(ReadError::Decode {
                topic: m.topic.to_string(),
                index: m.index,
                what: format!(
                    "schema is \"{other}\", not {} or {}",
                    crate::encode::RAW_IMAGE,
                    crate::encode::COMPRESSED_IMAGE
                ),
            });
        }
    };
    let v = parse_json(m)?;
    let raw = decode_base64(field(&v, "header_raw", m)?, m, "header_raw")?;
    if raw.len() != size_of::<FrameHeader>() {
        return Err(ReadError::Decode {
            topic: m.topic.to_string(),
            index: m.index,
            what: format!(
                "\"header_raw\" has {} bytes; a FrameHeader has {}",
                raw.len(),
                size_of::<FrameHeader>()
            ),
        });
    }
    let header: FrameHeader = bytemuck::pod_read_unaligned(&raw);
    let data = decode_base64(field(&v, "data", m)?, m, "data")?;
    let pixels = if compressed {
        let format = field(&v, "format", m)?;
        decompress_frame(&header, format, &data).map_err(|e| ReadError::Decode {
            topic: m.topic.to_string(),
            index: m.index,
            what: e.to_string(),
        })?
    } else {
        data
    };
    let expected = header.stride_bytes as usize * header.height_px as usize;
    if pixels.len() != expected {
        return Err(ReadError::Decode {
            topic: m.topic.to_string(),
            index: m.index,
            what: format!(
                "{} bytes of pixels; stride {} × height {} is {expected}",
                pixels.len(),
                header.stride_bytes,
                header.height_px
            ),
        });
    }
    Ok((header, pixels))
}

/// Why a compressed frame could not be decoded.
#[derive(Debug, thiserror::Error)]
pub enum FrameDecodeError {
    /// The message names a format deftgrip does not write.
    #[error("format \"{0}\" is not png or jpeg")]
    Format(String),
    /// The header's pixel format is none deftgrip knows.
    #[error("pixel format code {0} is not bgr8, rgb8 or mono8")]
    PixelFormat(u32),
    /// OpenCV could not decode the data.
    #[error("{format} data of {len} bytes does not decode: {what}")]
    Codec {
        /// `png` or `jpeg`.
        format: String,
        /// Bytes of data.
        len: usize,
        /// OpenCV's message.
        what: String,
    },
    /// The decoded image is not the one the header describes.
    #[error(
        "the {format} image is {width}×{height} with {channels} channel(s); the frame header says {want_width}×{want_height} {pixel_format}"
    )]
    Mismatch {
        /// `png` or `jpeg`.
        format: String,
        /// Decoded width.
        width: i32,
        /// Decoded height.
        height: i32,
        /// Decoded channels.
        channels: i32,
        /// Header width.
        want_width: u32,
        /// Header height.
        want_height: u32,
        /// Header pixel format name.
        pixel_format: &'static str,
    },
}

/// Decodes the PNG or JPEG `data` of a compressed frame (OpenCV's `imdecode`) into the pixels
/// `header` describes: its pixel format (an rgb8 frame swapped back from OpenCV's BGR) and its
/// stride (row padding zero), `stride_bytes × height_px` bytes.
pub fn decompress_frame(
    header: &FrameHeader,
    format: &str,
    data: &[u8],
) -> Result<Vec<u8>, FrameDecodeError> {
    use opencv::core::Mat;
    use opencv::prelude::*;
    if format != "png" && format != "jpeg" {
        return Err(FrameDecodeError::Format(format.to_string()));
    }
    let pixel_format = PixelFormat::try_from(header.pixel_format)
        .map_err(|_| FrameDecodeError::PixelFormat(header.pixel_format))?;
    let codec_err = |e: opencv::Error| FrameDecodeError::Codec {
        format: format.to_string(),
        len: data.len(),
        what: e.message,
    };
    let buf = Mat::from_slice(data).map_err(codec_err)?;
    let image = opencv::imgcodecs::imdecode(&buf, opencv::imgcodecs::IMREAD_UNCHANGED)
        .map_err(codec_err)?;
    let bpp = pixel_format.bytes_per_pixel() as usize;
    let (w, h) = (header.width_px as usize, header.height_px as usize);
    if image.empty()
        || image.cols() as usize != w
        || image.rows() as usize != h
        || image.channels() as usize != bpp
        || image.depth() != opencv::core::CV_8U
    {
        return Err(FrameDecodeError::Mismatch {
            format: format.to_string(),
            width: image.cols(),
            height: image.rows(),
            channels: image.channels(),
            want_width: header.width_px,
            want_height: header.height_px,
            pixel_format: crate::encode::image_encoding(header.pixel_format),
        });
    }
    let decoded = image.data_bytes().map_err(codec_err)?;
    let row = w * bpp;
    let stride = (header.stride_bytes as usize).max(row);
    let mut pixels = vec![0u8; stride * h];
    for (dst, src) in pixels
        .chunks_exact_mut(stride)
        .zip(decoded.chunks_exact(row))
    {
        dst[..row].copy_from_slice(src);
        if pixel_format == PixelFormat::Rgb8 {
            for px in dst[..row].chunks_exact_mut(3) {
                px.swap(0, 2);
            }
        }
    }
    Ok(pixels)
}
