//! The largest things a deftgrip recording holds, and the check of a frame header against
//! them: what the camera may publish, what the recorder can therefore write, and so what a
//! reader accepts before it allocates anything from a length it read.
//!
//! Every bound follows from the camera's frame limits: the camera refuses a size above
//! [`MAX_FRAME_SIDE_PX`] or [`MAX_FRAME_PIXELS`] (its `width_px`/`height_px`, a file's or a
//! device's own size), so no frame of more than [`MAX_FRAME_BYTES`] crosses shared memory; the
//! recorder writes a frame as one JSON message with its pixels in base64
//! ([`MAX_MESSAGE_BYTES`]), into chunks of at most [`MAX_CHUNK_TARGET_BYTES`] plus the message
//! that fills them ([`MAX_RECORD_BYTES`]). A record or a chunk declaring more than that is no
//! deftgrip recording, whatever the file's length.

use shm_types::{FrameHeader, PixelFormat};

/// The widest or tallest frame a camera publishes, pixels (4096: every machine-vision sensor
/// the cell is built for, 1280×1024 to 4096×3000, fits).
pub const MAX_FRAME_SIDE_PX: u32 = 4096;

/// The most pixels in one frame: 4096 × 3072 (12.6 MP).
pub const MAX_FRAME_PIXELS: u64 = 4096 * 3072;

/// The largest frame in bytes, `stride × height`: [`MAX_FRAME_PIXELS`] at 3 bytes per pixel
/// (36 MiB).
pub const MAX_FRAME_BYTES: u64 = MAX_FRAME_PIXELS * 3;

/// Room for the JSON fields of a frame message besides its base64 data (stamp, size, format,
/// `header_raw`: about 500 bytes in practice).
pub const MAX_FRAME_JSON_HEAD_BYTES: u64 = 4096;

/// The largest message the recorder writes: a frame of [`MAX_FRAME_BYTES`] in base64 (4 bytes
/// per 3) with its JSON head, 48 MiB + 4 KiB. PNG data is at most a few hundred bytes above
/// the raw pixels and JPEG data below them, so a compressed frame fits as well.
pub const MAX_MESSAGE_BYTES: u64 = MAX_FRAME_BYTES / 3 * 4 + 4 + MAX_FRAME_JSON_HEAD_BYTES;

/// The largest chunk target the recorder is configured with (`chunk_kb` ≤ 4096).
pub const MAX_CHUNK_TARGET_BYTES: u64 = 4096 * 1024;

/// Room in one chunk for its schema and channel records (a deftgrip schema is a few KiB).
pub const MAX_CHUNK_SCHEMA_BYTES: u64 = 1 << 20;

/// The longest record a deftgrip recording holds, bytes, and the most bytes one chunk
/// decompresses to: a chunk filled up to [`MAX_CHUNK_TARGET_BYTES`], then closed by the
/// largest message record (its 31 bytes of opcode, length and message header included), with
/// its schemas and channels. About 53 MiB: a reader never allocates more than this for one
/// record, whatever length the file declares.
pub const MAX_RECORD_BYTES: u64 =
    MAX_CHUNK_TARGET_BYTES + MAX_CHUNK_SCHEMA_BYTES + 31 + MAX_MESSAGE_BYTES;
const _: () = assert!(
    MAX_RECORD_BYTES < 64 << 20,
    "a record fits the 64 MiB the fuzz tests allow"
);

/// The most bytes zstd regenerates per compressed byte: a 128 KiB block from a 4-byte RLE
/// block (RFC 8878 §3.1.1.2: a 3-byte block header and one byte, Block_Maximum_Size 128 KiB).
pub const ZSTD_MAX_EXPANSION: u64 = 128 * 1024 / 4;

/// A frame header's layout, checked against the camera's limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLayout {
    /// Width, pixels.
    pub width_px: u32,
    /// Height, pixels.
    pub height_px: u32,
    /// Bytes from one row to the next (at least `width × bytes_per_pixel`).
    pub stride_bytes: u32,
    /// The pixel format.
    pub format: PixelFormat,
    /// Bytes per pixel of the format.
    pub bytes_per_pixel: u32,
    /// `stride × height`: the bytes of the frame's pixels.
    pub bytes: usize,
}

impl FrameLayout {
    /// Bytes of one row's pixels, without padding.
    pub fn row_bytes(&self) -> usize {
        self.width_px as usize * self.bytes_per_pixel as usize
    }
}

/// Why a frame header is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameHeaderError {
    /// The pixel format code is none deftgrip knows.
    #[error("pixel format code {0} is not bgr8 (1), rgb8 (2) or mono8 (3)")]
    PixelFormat(u32),
    /// A side is zero or above [`MAX_FRAME_SIDE_PX`], or the frame has more than
    /// [`MAX_FRAME_PIXELS`].
    #[error(
        "{width_px}×{height_px} px is outside the camera's limits: each side 1–{MAX_FRAME_SIDE_PX} px and at most {MAX_FRAME_PIXELS} px in all"
    )]
    Size {
        /// Width.
        width_px: u32,
        /// Height.
        height_px: u32,
    },
    /// The stride is shorter than a row, or `stride × height` is above [`MAX_FRAME_BYTES`].
    #[error(
        "stride {stride_bytes} bytes for {width_px} px of {bytes_per_pixel} byte(s) and {height_px} rows: the stride must be at least {row} bytes and stride × height at most {MAX_FRAME_BYTES}"
    )]
    Stride {
        /// Stride.
        stride_bytes: u32,
        /// Width.
        width_px: u32,
        /// Height.
        height_px: u32,
        /// Bytes per pixel.
        bytes_per_pixel: u32,
        /// `width × bytes_per_pixel`.
        row: u64,
    },
}

/// Checks `header` against the camera's limits before anything is allocated for its pixels:
/// a known pixel format, each side 1–[`MAX_FRAME_SIDE_PX`], at most [`MAX_FRAME_PIXELS`],
/// `stride ≥ width × bytes per pixel` and `stride × height ≤` [`MAX_FRAME_BYTES`].
pub fn check_frame_header(header: &FrameHeader) -> Result<FrameLayout, FrameHeaderError> {
    let format = PixelFormat::try_from(header.pixel_format)
        .map_err(|_| FrameHeaderError::PixelFormat(header.pixel_format))?;
    let (w, h) = (header.width_px, header.height_px);
    if w == 0
        || h == 0
        || w > MAX_FRAME_SIDE_PX
        || h > MAX_FRAME_SIDE_PX
        || u64::from(w) * u64::from(h) > MAX_FRAME_PIXELS
    {
        return Err(FrameHeaderError::Size {
            width_px: w,
            height_px: h,
        });
    }
    let bpp = format.bytes_per_pixel();
    let row = u64::from(w) * u64::from(bpp);
    let stride = header.stride_bytes;
    let bytes = u64::from(stride) * u64::from(h);
    if u64::from(stride) < row || bytes > MAX_FRAME_BYTES {
        return Err(FrameHeaderError::Stride {
            stride_bytes: stride,
            width_px: w,
            height_px: h,
            bytes_per_pixel: bpp,
            row,
        });
    }
    Ok(FrameLayout {
        width_px: w,
        height_px: h,
        stride_bytes: stride,
        format,
        bytes_per_pixel: bpp,
        bytes: bytes as usize,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(w: u32, h: u32, stride: u32, format: u32) -> FrameHeader {
        FrameHeader {
            width_px: w,
            height_px: h,
            stride_bytes: stride,
            pixel_format: format,
            ..FrameHeader::default()
        }
    }

    #[test]
    fn the_bounds_follow_from_the_largest_frame() {
        // 4096 × 3072 × 3 = 37 748 736 bytes; base64 is 4/3 of that, 50 331 648, plus the
        // JSON head; a chunk holds up to 4 MiB, its schemas and one such message.
        assert_eq!(MAX_FRAME_BYTES, 37_748_736);
        assert_eq!(MAX_MESSAGE_BYTES, 50_331_648 + 4 + 4096);
        assert_eq!(MAX_RECORD_BYTES, 4_194_304 + 1_048_576 + 31 + 50_335_748);
        let b64 = base64::encoded_len(MAX_FRAME_BYTES as usize, true).unwrap() as u64;
        assert!(b64 + MAX_FRAME_JSON_HEAD_BYTES <= MAX_MESSAGE_BYTES);
    }

    #[test]
    fn a_header_inside_the_limits_gives_its_layout() {
        let l = check_frame_header(&header(640, 480, 1920, PixelFormat::Bgr8.code())).unwrap();
        assert_eq!((l.bytes, l.row_bytes()), (1920 * 480, 1920));
        let l = check_frame_header(&header(4096, 3072, 4096, PixelFormat::Mono8.code())).unwrap();
        assert_eq!(l.bytes, 4096 * 3072);
    }

    #[test]
    fn stride_zero_huge_sizes_and_unknown_formats_are_refused() {
        let bgr = PixelFormat::Bgr8.code();
        assert!(matches!(
            check_frame_header(&header(4, 2, 0, bgr)),
            Err(FrameHeaderError::Stride { row: 12, .. })
        ));
        assert!(matches!(
            check_frame_header(&header(4, 2, 11, bgr)),
            Err(FrameHeaderError::Stride { .. })
        ));
        assert_eq!(
            check_frame_header(&header(70_000, 70_000, 210_000, bgr)),
            Err(FrameHeaderError::Size {
                width_px: 70_000,
                height_px: 70_000
            })
        );
        // Each side within 4096 but 16.8 MP in all.
        assert!(matches!(
            check_frame_header(&header(4096, 4096, 4096 * 3, bgr)),
            Err(FrameHeaderError::Size { .. })
        ));
        assert!(matches!(
            check_frame_header(&header(0, 2, 0, bgr)),
            Err(FrameHeaderError::Size { .. })
        ));
        // A padded stride that pushes the frame over 36 MiB.
        assert!(matches!(
            check_frame_header(&header(4096, 3072, 4096 * 4, bgr)),
            Err(FrameHeaderError::Stride { .. })
        ));
        assert_eq!(
            check_frame_header(&header(4, 2, 12, 9)),
            Err(FrameHeaderError::PixelFormat(9))
        );
    }
}
