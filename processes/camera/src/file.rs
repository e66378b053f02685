//! The `file` backend: a video file (any codec OpenCV's FFmpeg or GStreamer backend decodes), a
//! folder of images, sorted by name, or an MCAP recording of the recorder (`.mcap`: its
//! `camera/frame` messages, in recorded order, at the recorded frame rate).

use std::path::{Path, PathBuf};

use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;
use opencv::videoio::{self, VideoCapture};
use runtime::clock::monotonic_ns;
use shm_types::FrameHeader;

use crate::{CameraError, Capture, Captured, CopyCounts, Source, copy_into, wrap};

/// Image file extensions a folder source reads.
pub const IMAGE_EXTENSIONS: &[&str] = &[
    "png", "jpg", "jpeg", "bmp", "tif", "tiff", "ppm", "pgm", "webp",
];

#[derive(Debug)]
enum Reader {
    Video(VideoCapture),
    Images { files: Vec<PathBuf>, next: usize },
    Recorded { frames: Vec<Mat>, next: usize },
}

/// Frames from a video file or an image folder.
#[derive(Debug)]
pub struct FileSource {
    name: String,
    reader: Reader,
    size: (u32, u32),
    native: (u32, u32),
    fps: f64,
    looping: bool,
    first: Option<Mat>,
    frame: Mat,
    scratch: Mat,
    index: u64,
    copies: CopyCounts,
}

fn open_err(path: &Path, what: impl Into<String>) -> CameraError {
    CameraError::Open {
        source_name: path.display().to_string(),
        what: what.into(),
    }
}

fn cv_err(name: &str, error: opencv::Error) -> CameraError {
    CameraError::OpenCv {
        source_name: name.to_string(),
        error,
    }
}

/// Compares two file names in natural order: runs of digits as numbers (`frame9` before
/// `frame10`), the rest as text.
pub fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    use std::cmp::Ordering;
    let digits = |s: &str| s.bytes().take_while(u8::is_ascii_digit).count();
    let first_char = |s: &str| s.chars().next().map_or(0, char::len_utf8);
    let (mut a, mut b) = (a, b);
    while !a.is_empty() && !b.is_empty() {
        let (da, db) = (digits(a), digits(b));
        let (ord, ta, tb) = if da > 0 && db > 0 {
            // Numbers: fewer significant digits is smaller, then digit by digit; equal values
            // with fewer leading zeros first, so that the order is total.
            let (na, nb) = (
                a[..da].trim_start_matches('0'),
                b[..db].trim_start_matches('0'),
            );
            let ord = na.len().cmp(&nb.len()).then(na.cmp(nb)).then(da.cmp(&db));
            (ord, da, db)
        } else {
            let (ca, cb) = (first_char(a), first_char(b));
            (a[..ca].cmp(&b[..cb]), ca, cb)
        };
        if ord != Ordering::Equal {
            return ord;
        }
        a = &a[ta..];
        b = &b[tb..];
    }
    a.len().cmp(&b.len())
}

/// A file name with its last run of digits replaced by `#`: files of one sequence share it
/// (`cam0_frame#.png`), two cameras' frames do not.
pub fn name_pattern(name: &str) -> String {
    let bytes = name.as_bytes();
    let Some(end) = bytes.iter().rposition(u8::is_ascii_digit) else {
        return name.to_string();
    };
    let start = bytes[..end]
        .iter()
        .rposition(|b| !b.is_ascii_digit())
        .map_or(0, |i| i + 1);
    format!("{}#{}", &name[..start], &name[end + 1..])
}

/// The image files of `dir`, in natural order (`frame9` before `frame10`).
pub fn image_files(dir: &Path) -> Result<Vec<PathBuf>, CameraError> {
    image_files_matching(dir, None)
}

/// The image files of `dir` whose names match `pattern` (a shell glob: `*`, `?`, `[…]`;
/// all image files when `None`), in natural order. Warns when the files chosen follow more
/// than one name pattern (two cameras' frames interleaved, say).
pub fn image_files_matching(
    dir: &Path,
    pattern: Option<&str>,
) -> Result<Vec<PathBuf>, CameraError> {
    let glob = pattern
        .map(|p| {
            glob::Pattern::new(p)
                .map_err(|e| open_err(dir, format!("--glob {p:?} is not a glob pattern: {e}")))
        })
        .transpose()?;
    let entries = std::fs::read_dir(dir)
        .map_err(|e| open_err(dir, format!("cannot list the folder: {e}")))?;
    let mut files: Vec<(String, PathBuf)> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| IMAGE_EXTENSIONS.contains(&x.to_ascii_lowercase().as_str()))
        })
        .filter_map(|p| Some((p.file_name()?.to_str()?.to_string(), p)))
        .filter(|(name, _)| glob.as_ref().is_none_or(|g| g.matches(name)))
        .collect();
    files.sort_by(|a, b| natural_cmp(&a.0, &b.0));
    if files.is_empty() {
        return Err(open_err(
            dir,
            match pattern {
                None => format!(
                    "the folder holds no image files (looked for .{})",
                    IMAGE_EXTENSIONS.join(", .")
                ),
                Some(p) => format!(
                    "no image file (.{}) matches --glob {p:?}",
                    IMAGE_EXTENSIONS.join(", .")
                ),
            },
        ));
    }
    let mut patterns: Vec<(String, usize)> = Vec::new();
    for (name, _) in &files {
        let p = name_pattern(name);
        match patterns.iter_mut().find(|(q, _)| *q == p) {
            Some((_, n)) => *n += 1,
            None => patterns.push((p, 1)),
        }
    }
    if patterns.len() > 1 {
        let list: Vec<String> = patterns.iter().map(|(p, n)| format!("{p} ({n})")).collect();
        tracing::warn!(
            "{}: the images follow {} name patterns: {}; read as one sequence in natural order — choose one with --glob",
            dir.display(),
            patterns.len(),
            list.join(", ")
        );
    }
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

/// Reads one image of a folder. A PNG's or JPEG's declared size is checked against the
/// camera's limits before OpenCV decodes it (a PNG header declaring 70000×70000 px would have
/// it reserve 14.7 GB); other formats are left to OpenCV's own pixel limit.
fn read_image(path: &Path) -> Result<Mat, CameraError> {
    let bytes =
        std::fs::read(path).map_err(|e| open_err(path, format!("cannot read the image: {e}")))?;
    if let Some(declared) = recording::read::declared_image_size(&bytes) {
        let (w, h) = declared.map_err(|what| open_err(path, what))?;
        crate::check_frame_size((w, h)).map_err(|what| {
            open_err(
                path,
                format!("the image declares {w}×{h} px in its header: {what}"),
            )
        })?;
    }
    let data = Mat::from_slice(&bytes).map_err(|e| cv_err(&path.display().to_string(), e))?;
    let m = imgcodecs::imdecode(&data, imgcodecs::IMREAD_COLOR)
        .map_err(|e| cv_err(&path.display().to_string(), e))?;
    if m.empty() {
        return Err(open_err(
            path,
            "OpenCV's imread could not decode this image (tried every imgcodecs decoder)",
        ));
    }
    Ok(m)
}

/// The most bytes the decoded frames of one recording may take together (the `file` backend
/// holds every frame of a recording in memory): 2 GiB, a minute of 640×480 bgr8 at 30 fps
/// with room to spare. A longer recording is refused at open, before its frames are made.
pub const MAX_RECORDED_FRAME_BYTES: u64 = 2 << 30;

/// The `Mat` (8-bit BGR or grey) of one recorded frame: `header` as it was recorded and its
/// `pixels`, `stride × height` bytes as they crossed shared memory. The header is checked
/// against the camera's limits ([`recording::limits::check_frame_header`]: a known format,
/// sides within 1–4096 px, `stride ≥ width × bytes per pixel`) and the pixels against the
/// header before the `Mat` is made.
pub fn frame_mat(header: &FrameHeader, pixels: &[u8]) -> Result<Mat, String> {
    use shm_types::PixelFormat;
    let layout = recording::limits::check_frame_header(header)
        .map_err(|e| format!("frame {}: {e}", header.frame_index))?;
    if pixels.len() < layout.bytes {
        return Err(format!(
            "frame {}: {} bytes of pixels; stride {} × height {} needs {}",
            header.frame_index,
            pixels.len(),
            layout.stride_bytes,
            layout.height_px,
            layout.bytes
        ));
    }
    let typ = match layout.format {
        PixelFormat::Bgr8 | PixelFormat::Rgb8 => opencv::core::CV_8UC3,
        PixelFormat::Mono8 => opencv::core::CV_8UC1,
    };
    let (row, stride) = (layout.row_bytes(), layout.stride_bytes as usize);
    let made = (|| -> opencv::Result<Mat> {
        // Both sides are at most 4096 (checked above): they fit an i32.
        let mut mat = Mat::new_rows_cols_with_default(
            layout.height_px as i32,
            layout.width_px as i32,
            typ,
            opencv::core::Scalar::all(0.0),
        )?;
        let dst = mat.data_bytes_mut()?;
        for (out, src) in dst.chunks_exact_mut(row).zip(pixels.chunks(stride)) {
            out.copy_from_slice(&src[..row]);
        }
        if layout.format == PixelFormat::Rgb8 {
            let mut bgr = Mat::default();
            opencv::imgproc::cvt_color_def(&mat, &mut bgr, opencv::imgproc::COLOR_RGB2BGR)?;
            mat = bgr;
        }
        Ok(mat)
    })();
    made.map_err(|e| format!("frame {}: OpenCV: {e}", header.frame_index))
}

/// The `camera/frame` messages of an MCAP recording as images (BGR or grey), and the frame
/// rate they were captured at (from the median interval of their capture times; 0 when there
/// is one frame). A file cut off by SIGKILL is read up to its last complete chunk; a frame
/// outside the camera's limits, or frames of more than [`MAX_RECORDED_FRAME_BYTES`] in all,
/// are refused.
fn recorded_frames(path: &Path) -> Result<(Vec<Mat>, f64), CameraError> {
    let mut frames = Vec::new();
    let mut origins = Vec::new();
    let mut total_bytes = 0u64;
    let mut failure: Option<CameraError> = None;
    let info = recording::read::read_file(path, |m| -> Result<(), recording::read::ReadError> {
        if m.topic != shm_types::service::CAMERA_FRAME.name || failure.is_some() {
            return Ok(());
        }
        let (header, pixels) = recording::read::decode_frame(m)?;
        total_bytes += pixels.len() as u64;
        if total_bytes > MAX_RECORDED_FRAME_BYTES {
            failure = Some(open_err(
                path,
                format!(
                    "its frames up to frame {} take {total_bytes} bytes decoded; the file backend holds at most {MAX_RECORDED_FRAME_BYTES} bytes of a recording's frames: cut the recording or play a video",
                    header.frame_index
                ),
            ));
            return Ok(());
        }
        match frame_mat(&header, &pixels) {
            Ok(mat) => {
                frames.push(mat);
                origins.push(header.stamp.origin_ns);
            }
            Err(what) => failure = Some(open_err(path, what)),
        }
        Ok(())
    })
    .map_err(|e| open_err(path, e.to_string()))?
    .map_err(|e| open_err(path, e.to_string()))?;
    if let Some(e) = failure {
        return Err(e);
    }
    if frames.is_empty() {
        return Err(open_err(
            path,
            format!(
                "no camera/frame messages in the recording; its topics: {}",
                info.per_topic
                    .keys()
                    .map(String::as_str)
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    }
    let mut dts: Vec<u64> = origins
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .filter(|&d| d > 0)
        .collect();
    dts.sort_unstable();
    let fps = dts.get(dts.len() / 2).map_or(0.0, |&d| 1e9 / d as f64);
    Ok((frames, fps))
}

impl FileSource {
    /// Opens `path` and decodes its first frame. Frames are delivered at `size` (resized when
    /// the file's differs), or at the file's own size when `size` is `None`.
    pub fn open(path: &Path, size: Option<(u32, u32)>, looping: bool) -> Result<Self, CameraError> {
        FileSource::open_matching(path, size, looping, None)
    }

    /// As [`FileSource::open`]; in a folder, only the images whose names match the glob
    /// `pattern` ([`image_files_matching`]).
    pub fn open_matching(
        path: &Path,
        size: Option<(u32, u32)>,
        looping: bool,
        pattern: Option<&str>,
    ) -> Result<Self, CameraError> {
        if !path.exists() {
            return Err(open_err(path, "no such file or folder"));
        }
        let name = path.display().to_string();
        let (reader, first, fps) = if path.extension().is_some_and(|x| x == "mcap") {
            let (frames, fps) = recorded_frames(path)?;
            let first = frames[0].clone();
            (Reader::Recorded { frames, next: 1 }, first, fps)
        } else if path.is_dir() {
            let files = image_files_matching(path, pattern)?;
            let first = read_image(&files[0])?;
            (Reader::Images { files, next: 1 }, first, 0.0)
        } else {
            // FFmpeg alone: with every backend (CAP_ANY) a file FFmpeg cannot read goes on to
            // GStreamer, which prints screens of warnings before the same failure.
            let mut cap =
                VideoCapture::from_file(path, videoio::CAP_FFMPEG).map_err(|e| cv_err(&name, e))?;
            if !cap.is_opened().map_err(|e| cv_err(&name, e))? {
                return Err(open_err(
                    path,
                    "OpenCV's FFmpeg backend could not open it as a video; \
                     accepted: a video file FFmpeg decodes (mp4, avi, mkv, webm, …), a folder of images, or a .mcap recording",
                ));
            }
            let mut first = Mat::default();
            let ok = cap.read(&mut first).map_err(|e| cv_err(&name, e))?;
            if !ok || first.empty() {
                return Err(open_err(
                    path,
                    "the video opened but its first frame could not be decoded",
                ));
            }
            let fps = cap.get(videoio::CAP_PROP_FPS).unwrap_or(0.0);
            (
                Reader::Video(cap),
                first,
                if fps.is_finite() && fps > 0.0 {
                    fps
                } else {
                    0.0
                },
            )
        };
        let native = (first.cols() as u32, first.rows() as u32);
        let size = size.filter(|&(w, h)| w > 0 && h > 0).unwrap_or(native);
        crate::check_frame_size(size).map_err(|what| {
            open_err(
                path,
                format!(
                    "its frames are {}×{} px and would be published at {}×{}: {what}; give width_px and height_px to resize them",
                    native.0, native.1, size.0, size.1
                ),
            )
        })?;
        Ok(FileSource {
            name,
            reader,
            size,
            native,
            fps,
            looping,
            first: Some(first),
            frame: Mat::default(),
            scratch: Mat::default(),
            index: 0,
            copies: CopyCounts::default(),
        })
    }

    /// The size the file's frames have.
    pub fn native_size(&self) -> (u32, u32) {
        self.native
    }

    fn rewind(&mut self) -> Result<bool, CameraError> {
        if !self.looping {
            return Ok(false);
        }
        match &mut self.reader {
            Reader::Video(cap) => {
                cap.set(videoio::CAP_PROP_POS_FRAMES, 0.0)
                    .map_err(|e| cv_err(&self.name, e))?;
            }
            Reader::Images { next, .. } | Reader::Recorded { next, .. } => *next = 0,
        }
        Ok(true)
    }

    /// Reads the next frame straight into the sample when sizes agree; `Ok(None)` at the end.
    fn next_in_place(
        &mut self,
        pixels: &mut [u8],
        stride: usize,
    ) -> Result<Option<()>, CameraError> {
        let Reader::Video(cap) = &mut self.reader else {
            return Ok(None);
        };
        let Some(dst) = wrap(pixels, stride, self.size) else {
            return Ok(None);
        };
        let mut dst = dst.map_err(|e| cv_err(&self.name, e))?;
        let before = dst.data();
        if !cap.read(&mut dst).map_err(|e| cv_err(&self.name, e))? {
            return Ok(None);
        }
        if dst.data() != before || dst.typ() != opencv::core::CV_8UC3 {
            // The decoder changed size or format mid-stream: copy this frame once.
            let moved = dst.try_clone().map_err(|e| cv_err(&self.name, e))?;
            drop(dst);
            copy_into(&moved, pixels, stride, self.size, &mut self.scratch)
                .map_err(|e| cv_err(&self.name, e))?;
            self.copies.copied += 1;
        } else {
            self.copies.in_place += 1;
        }
        Ok(Some(()))
    }

    fn read_next(&mut self) -> Result<bool, CameraError> {
        match &mut self.reader {
            Reader::Video(cap) => cap
                .read(&mut self.frame)
                .map_err(|e| cv_err(&self.name, e))
                .map(|ok| ok && !self.frame.empty()),
            Reader::Images { files, next } => {
                let Some(path) = files.get(*next) else {
                    return Ok(false);
                };
                *next += 1;
                self.frame = read_image(path)?;
                Ok(true)
            }
            Reader::Recorded { frames, next } => {
                let Some(frame) = frames.get(*next) else {
                    return Ok(false);
                };
                *next += 1;
                self.frame = frame.clone();
                Ok(true)
            }
        }
    }
}

impl Source for FileSource {
    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn fps(&self) -> f64 {
        self.fps
    }

    fn capture(&mut self, pixels: &mut [u8], stride: usize) -> Result<Capture, CameraError> {
        let done = if let Some(first) = self.first.take() {
            copy_into(&first, pixels, stride, self.size, &mut self.scratch)
                .map_err(|e| cv_err(&self.name, e))?;
            self.copies.copied += 1;
            true
        } else {
            false
        };
        if !done {
            let in_place = matches!(self.reader, Reader::Video(_))
                && self.native == self.size
                && stride == self.size.0 as usize * 3;
            let mut got = false;
            for attempt in 0..2 {
                if attempt == 1 && !self.rewind()? {
                    return Ok(Capture::End);
                }
                if in_place {
                    if self.next_in_place(pixels, stride)?.is_some() {
                        got = true;
                        break;
                    }
                } else if self.read_next()? {
                    copy_into(&self.frame, pixels, stride, self.size, &mut self.scratch)
                        .map_err(|e| cv_err(&self.name, e))?;
                    self.copies.copied += 1;
                    got = true;
                    break;
                }
            }
            if !got {
                return Ok(Capture::End);
            }
        }
        let captured = Captured {
            captured_ns: monotonic_ns(),
            frame_index: self.index,
            exposure_us: 0.0,
            dropped: 0,
        };
        self.index += 1;
        Ok(Capture::Frame(captured))
    }

    fn copies(&self) -> CopyCounts {
        self.copies
    }

    fn name(&self) -> &str {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use recording::writer::{ChannelDef, Recording, WriterOptions};
    use shm_types::{FrameHeader, PixelFormat, Stamp};

    #[test]
    fn names_sort_in_natural_order_and_a_glob_picks_one_camera() {
        let mut names = vec![
            "frame10.png",
            "frame9.png",
            "frame010.png",
            "frame1.png",
            "a.png",
        ];
        names.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            names,
            [
                "a.png",
                "frame1.png",
                "frame9.png",
                "frame10.png",
                "frame010.png"
            ]
        );
        assert_eq!(name_pattern("cam0_frame0012.png"), "cam0_frame#.png");
        assert_eq!(name_pattern("still.png"), "still.png");
        let dir = tempfile::tempdir().unwrap();
        let img = Mat::new_rows_cols_with_default(2, 3, opencv::core::CV_8UC3, 0.into()).unwrap();
        for name in [
            "cam0_9.png",
            "cam1_9.png",
            "cam0_10.png",
            "cam1_10.png",
            "notes.txt",
        ] {
            let path = dir.path().join(name);
            if name.ends_with(".png") {
                assert!(imgcodecs::imwrite(&path, &img, &opencv::core::Vector::new()).unwrap());
            } else {
                std::fs::write(&path, "x").unwrap();
            }
        }
        let names = |files: Vec<PathBuf>| -> Vec<String> {
            files
                .iter()
                .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
                .collect()
        };
        assert_eq!(
            names(image_files(dir.path()).unwrap()),
            ["cam0_9.png", "cam0_10.png", "cam1_9.png", "cam1_10.png"]
        );
        assert_eq!(
            names(image_files_matching(dir.path(), Some("cam1_*")).unwrap()),
            ["cam1_9.png", "cam1_10.png"]
        );
        let e = image_files_matching(dir.path(), Some("cam2_*")).unwrap_err();
        assert!(e.to_string().contains("matches --glob \"cam2_*\""), "{e}");
        assert!(image_files_matching(dir.path(), Some("[")).is_err());
    }

    #[test]
    fn an_mcap_recording_plays_its_frames_in_order_at_the_recorded_rate() {
        let dir = tempfile::tempdir().unwrap();
        let channels = vec![ChannelDef {
            topic: "camera/frame".into(),
            schema_name: recording::encode::RAW_IMAGE.into(),
            schema: recording::encode::raw_image_schema(),
        }];
        let options = WriterOptions {
            dir: dir.path().to_path_buf(),
            name: "frames".into(),
            chunk_bytes: 4096,
            zstd: true,
            max_bytes: 0,
            max_duration_ns: 0,
        };
        let mut rec = Recording::new(options, channels, Default::default(), Vec::new());
        let path = rec.open(0).unwrap().to_path_buf();
        let (w, h) = (4u32, 2u32);
        let mut buf = Vec::new();
        for k in 0..3u64 {
            let header = FrameHeader {
                stamp: Stamp {
                    seq: k + 1,
                    origin_ns: 1_000_000_000 + k * 40_000_000,
                    ..Stamp::default()
                },
                frame_index: k,
                width_px: w,
                height_px: h,
                stride_bytes: w * 3,
                pixel_format: PixelFormat::Bgr8.code(),
                ..FrameHeader::default()
            };
            let pixels = vec![10 * (k as u8 + 1); (w * h * 3) as usize];
            recording::encode::encode_frame(&header, &pixels, &mut buf);
            rec.write(0, k + 1, header.stamp.origin_ns, 0, &buf)
                .unwrap();
        }
        rec.close(&Default::default()).unwrap();

        let mut src = FileSource::open(&path, None, false).unwrap();
        assert_eq!(src.size(), (w, h));
        assert!((src.fps() - 25.0).abs() < 1e-9, "fps {}", src.fps());
        let mut out = vec![0u8; (w * h * 3) as usize];
        for k in 0..3u8 {
            let got = src.capture(&mut out, (w * 3) as usize).unwrap();
            assert!(matches!(got, Capture::Frame(_)), "frame {k}");
            assert!(out.iter().all(|&b| b == 10 * (k + 1)), "frame {k}: {out:?}");
        }
        assert!(matches!(
            src.capture(&mut out, (w * 3) as usize).unwrap(),
            Capture::End
        ));
    }
}
