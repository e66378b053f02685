//! The camera as a graph process ([`runtime::contract::Process`]): periodic at the entry's
//! `period`, each release writes one frame in place into `camera/frame` (a loaned
//! shared-memory sample on the realtime executor).
//!
//! Backends: `sim` renders the newest `world/scene` of the simulated cell
//! ([`world::render::render`]); `device` ([`DeviceSource`]) and `file` ([`FileSource`]) capture
//! through OpenCV. A frame that cannot be loaned (every sample still held by readers) is
//! dropped and counted in the next frame's `dropped`.
//!
//! A `device` or `file` camera whose frames stop changing while their capture stamps stay
//! fresh (a frozen driver, a buffer that no longer updates) is frozen ([`FrozenCheck`], after
//! `frozen_frames` identical frames): it withholds those frames, reports
//! [`ProcessState::Faulted`] in its heartbeat and logs why, as the tactile process does for a
//! lost board, until the picture changes. The `sim` backend is not checked: it stamps a frame
//! with its scene's origin, so a scene repeated because the world stopped arrives stale and
//! every input's `max_age` already rejects it.

use runtime::contract::{InPort, Inbox, Outbox, Ports, Process, StepError, Wake};
use runtime::{Flow, Invalid, ProcessSpec, Release};
use shm_types::{FrameHeader, PixelFormat, ProcessState, SceneState, service};

use crate::device::DeviceSource;
use crate::file::FileSource;
use crate::{CameraParams, Capture, Frozen, FrozenCheck, Source, check_frame_size, pixel_hash};

/// Where frames come from.
enum Backend {
    /// Renders the newest scene of the simulated cell.
    Sim {
        scene: Box<Option<SceneState>>,
        index: u64,
    },
    /// A device or a file.
    Real(Box<dyn Source>),
}

/// The `camera` process.
pub struct Camera {
    name: String,
    backend: Backend,
    size: (u32, u32),
    /// Frames that could not be loaned so far.
    loan_failures: u32,
    ended: bool,
    sent: u64,
    /// Identical frames with fresh stamps (`device` and `file`).
    frozen: FrozenCheck,
    /// What the last frame changed in the frozen check, logged after the send.
    frozen_change: Option<Frozen>,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera")
            .field("name", &self.name)
            .field("size", &self.size)
            .field("sent", &self.sent)
            .finish_non_exhaustive()
    }
}

impl runtime::Validate for CameraParams {
    /// A period, a size for the sim backend, a source for the others.
    fn validate_params(&self, entry: &ProcessSpec) -> Result<(), Invalid> {
        if !matches!(entry.release, Release::Periodic(_)) {
            return Err(Invalid::new(
                "",
                "a camera is periodic: give it `period = \"33 ms\"` (its frame period)",
            ));
        }
        match entry.backend.as_str() {
            "sim" if self.width_px == 0 || self.height_px == 0 => Err(Invalid::new(
                "width_px",
                "the sim backend renders a frame of width_px × height_px: both must be > 0",
            )),
            "file" if self.path.is_none() => Err(Invalid::new(
                "path",
                "missing; the file backend needs a video file or an image folder",
            )),
            "sim" | "device" | "file" => {
                if self.width_px > 0 && self.height_px > 0 {
                    check_frame_size((self.width_px, self.height_px))
                        .map_err(|e| Invalid::new("width_px", e))?;
                }
                if self.frozen_frames == 1 {
                    return Err(Invalid::new(
                        "frozen_frames",
                        "1 would call every frame frozen; give 0 (no check) or at least 2 identical frames in a row",
                    ));
                }
                Ok(())
            }
            other => Err(Invalid::new(
                "",
                format!(
                    "backend \"{other}\": a camera accepts backend = \"sim\", \"device\" or \"file\""
                ),
            )),
        }
    }
}

impl Camera {
    /// Frames sent so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// The frozen-camera check: episodes and frames withheld so far.
    pub fn frozen(&self) -> &FrozenCheck {
        &self.frozen
    }

    /// Fills one frame from the backend; `false` when there is none to send.
    fn fill(
        &mut self,
        scene: Option<SceneState>,
        header: &mut FrameHeader,
        pixels: &mut [u8],
    ) -> Result<bool, StepError> {
        let (w, h) = self.size;
        let stride = w * PixelFormat::Bgr8.bytes_per_pixel();
        header.width_px = w;
        header.height_px = h;
        header.stride_bytes = stride;
        header.pixel_format = PixelFormat::Bgr8.code();
        match &mut self.backend {
            Backend::Sim { scene: last, index } => {
                if scene.is_some() {
                    **last = scene;
                }
                let Some(scene) = last.as_ref() else {
                    return Ok(false);
                };
                world::render::render(scene, pixels, w, h, stride, PixelFormat::Bgr8)
                    .map_err(|e| StepError::Process(format!("render: {e}")))?;
                header.stamp.origin_ns = scene.stamp.origin_ns;
                header.frame_index = *index;
                header.dropped = self.loan_failures;
                *index += 1;
                Ok(true)
            }
            Backend::Real(source) => match source.capture(pixels, stride as usize) {
                Ok(Capture::Frame(c)) => {
                    header.stamp.origin_ns = c.captured_ns;
                    header.frame_index = c.frame_index;
                    header.exposure_us = c.exposure_us;
                    header.dropped = c.dropped.saturating_add(self.loan_failures);
                    let frame = (stride * h) as usize;
                    let seen = self.frozen.observe(pixel_hash(&pixels[..frame]));
                    if seen != Frozen::Live {
                        self.frozen_change = Some(seen);
                    }
                    Ok(matches!(seen, Frozen::Live | Frozen::Thawed { .. }))
                }
                Ok(Capture::End) => {
                    self.ended = true;
                    Ok(false)
                }
                Err(e) => Err(StepError::Process(e.to_string())),
            },
        }
    }
}

impl Process for Camera {
    const KIND: &'static str = "camera";
    type Params = CameraParams;
    const PORTS: Ports = Ports {
        // The scene is read at each release (newest only): the world's publications need not
        // wake the camera.
        inputs: &[InPort::optional(service::WORLD_SCENE).quiet()],
        outputs: &[service::CAMERA_FRAME],
    };

    fn new(p: &CameraParams, entry: &ProcessSpec) -> Result<Self, Invalid> {
        let configured = (p.width_px, p.height_px);
        let (backend, size) = match entry.backend.as_str() {
            "sim" => {
                runtime::contract::require_input(entry, service::WORLD_SCENE, "the sim backend")?;
                (
                    Backend::Sim {
                        scene: Box::new(None),
                        index: 0,
                    },
                    configured,
                )
            }
            "device" => {
                let d = DeviceSource::open(&p.device, p.api, configured, p.fps, p.exposure_us)
                    .map_err(|e| Invalid::new("device", e.to_string()))?;
                tracing::info!(device = %p.device, in_place = d.in_place(), "camera opened");
                let size = d.size();
                check_frame_size(size).map_err(|e| {
                    Invalid::new(
                        "device",
                        format!("{} delivers {}×{} px: {e}", p.device, size.0, size.1),
                    )
                })?;
                (Backend::Real(Box::new(d)), size)
            }
            _ => {
                let path = p
                    .path
                    .as_ref()
                    .expect("validated: the file backend has a path");
                let size = (p.width_px > 0 && p.height_px > 0).then_some(configured);
                let f = FileSource::open(path, size, p.loop_at_end)
                    .map_err(|e| Invalid::new("path", e.to_string()))?;
                let size = f.size();
                (Backend::Real(Box::new(f)), size)
            }
        };
        Ok(Camera {
            name: entry.name.clone(),
            backend,
            size,
            loan_failures: 0,
            ended: false,
            sent: 0,
            frozen: FrozenCheck::new(p.frozen_frames),
            frozen_change: None,
        })
    }

    fn frame_bytes(&self, _topic: service::Topic) -> usize {
        (self.size.0 * PixelFormat::Bgr8.bytes_per_pixel()) as usize * self.size.1 as usize
    }

    fn step(
        &mut self,
        wake: Wake,
        _now_ns: u64,
        inbox: &mut impl Inbox,
        out: &mut impl Outbox,
    ) -> Result<Flow, StepError> {
        if wake == Wake::Input {
            return Ok(Flow::Continue);
        }
        let mut scene = None;
        while let Some(s) = inbox.next::<SceneState>(service::WORLD_SCENE)? {
            scene = Some(s);
        }
        let len = self.frame_bytes(service::CAMERA_FRAME);
        let mut failure = None;
        let sent = out.send_frame(service::CAMERA_FRAME, len, |header, pixels| {
            match self.fill(scene, header, pixels) {
                Ok(filled) => filled,
                Err(e) => {
                    failure = Some(e);
                    false
                }
            }
        });
        if let Some(e) = failure {
            return Err(e);
        }
        match self.frozen_change.take() {
            Some(Frozen::Froze { run, hash }) => tracing::warn!(
                process = %self.name,
                frozen = self.frozen.episodes,
                "camera frozen: {run} identical frames in a row (pixel hash {hash:016x}) with fresh capture stamps, a frozen driver or a buffer that no longer updates; its frames are withheld and its heartbeat says Faulted until the picture changes"
            ),
            Some(Frozen::Thawed { withheld }) => tracing::info!(
                process = %self.name,
                "camera picture changes again after {withheld} identical frames withheld"
            ),
            _ => {}
        }
        match sent {
            Ok(true) => self.sent += 1,
            Ok(false) => {}
            Err(e) => {
                // No free sample (every one is still held by readers): the frame is dropped.
                self.loan_failures = self.loan_failures.saturating_add(1);
                tracing::debug!("frame dropped: {e}");
            }
        }
        Ok(if self.ended {
            Flow::Stop
        } else {
            Flow::Continue
        })
    }

    fn state(&self) -> ProcessState {
        if self.ended {
            ProcessState::Stopping
        } else if self.frozen.frozen() {
            // A camera that no longer sees is a device fault the supervisor answers.
            ProcessState::Faulted
        } else {
            ProcessState::Running
        }
    }

    fn stop(&mut self) {
        if let Backend::Real(source) = &self.backend {
            let c = source.copies();
            tracing::info!(
                process = %self.name,
                source = source.name(),
                in_place = c.in_place,
                copied = c.copied,
                frozen = self.frozen.episodes,
                withheld = self.frozen.withheld,
                "camera stopped after {} frames",
                self.sent
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::contract::{Mailbox, Sent};
    use shm_types::Message;

    fn entry(backend: &str) -> ProcessSpec {
        let text = format!(
            r#"
[graph]
name = "camera-test"
prefix = "camtest"
[[process]]
name = "world"
kind = "world"
period = "1 ms"
outputs = ["world/scene"]
[[process]]
name = "camera"
kind = "camera"
backend = "{backend}"
period = "33 ms"
outputs = ["camera/frame"]
[[process.input]]
service = "world/scene"
"#
        );
        let g = runtime::Graph::parse(std::path::Path::new("camera.toml"), &text, None, 2).unwrap();
        g.processes
            .into_iter()
            .find(|p| p.name == "camera")
            .unwrap()
    }

    #[test]
    fn the_sim_backend_renders_the_newest_scene_and_stamps_its_capture() {
        let e = entry("sim");
        let p = CameraParams {
            width_px: 64,
            height_px: 48,
            ..CameraParams::default()
        };
        let mut cam = Camera::new(&p, &e).unwrap();
        let mut inbox = Mailbox::default();
        let mut out = Sent::default();
        out.begin(0);
        // No scene yet: nothing to render, nothing sent.
        cam.step(Wake::Release, 0, &mut inbox, &mut out).unwrap();
        assert!(out.frames.is_empty());
        let mut old = <SceneState as bytemuck::Zeroable>::zeroed();
        old.stamp.origin_ns = 1_000;
        let mut new = old;
        new.stamp.origin_ns = 2_000;
        inbox.deliver(service::WORLD_SCENE.name, old.wrap());
        inbox.deliver(service::WORLD_SCENE.name, new.wrap());
        out.begin(33_000_000);
        cam.step(Wake::Release, 33_000_000, &mut inbox, &mut out)
            .unwrap();
        let (topic, h) = out.frames[0];
        assert_eq!(topic, service::CAMERA_FRAME.name);
        assert_eq!((h.width_px, h.height_px, h.stride_bytes), (64, 48, 192));
        assert_eq!(
            h.stamp.origin_ns, 2_000,
            "the newest scene is the one rendered"
        );
        assert_eq!(h.stamp.publish_ns, 33_000_000);
        assert_eq!(out.pixels.len(), 64 * 48 * 3);
        assert!(inbox.is_empty());
        // The next release renders the same scene again as the next frame.
        out.begin(66_000_000);
        cam.step(Wake::Release, 66_000_000, &mut inbox, &mut out)
            .unwrap();
        assert_eq!(out.frames[0].1.frame_index, 1);
        assert_eq!(cam.sent(), 2);
    }

    #[test]
    fn a_file_camera_whose_frames_stop_changing_is_faulted_and_withholds_them_until_they_change() {
        use opencv::core::{Mat, Scalar, Vector};
        use opencv::prelude::*;
        let dir = tempfile::tempdir().unwrap();
        // Four identical images, then one that differs in one pixel.
        let still =
            Mat::new_rows_cols_with_default(8, 16, opencv::core::CV_8UC3, Scalar::all(90.0))
                .unwrap();
        for name in ["a.png", "b.png", "c.png", "d.png"] {
            let path = dir.path().join(name);
            assert!(opencv::imgcodecs::imwrite(&path, &still, &Vector::new()).unwrap());
        }
        let mut moved = still.try_clone().unwrap();
        *moved.at_2d_mut::<opencv::core::Vec3b>(7, 15).unwrap() = [91, 90, 90].into();
        let path = dir.path().join("e.png");
        assert!(opencv::imgcodecs::imwrite(&path, &moved, &Vector::new()).unwrap());

        let p = CameraParams {
            width_px: 0,
            height_px: 0,
            path: Some(dir.path().to_path_buf()),
            frozen_frames: 3,
            ..CameraParams::default()
        };
        let mut cam = Camera::new(&p, &entry("file")).unwrap();
        let mut inbox = Mailbox::default();
        let mut out = Sent::default();
        let (mut sent, mut states) = (Vec::new(), Vec::new());
        for k in 0..5u64 {
            out.begin(k * 33_000_000);
            cam.step(Wake::Release, k * 33_000_000, &mut inbox, &mut out)
                .unwrap();
            sent.push(out.frames.len());
            states.push(cam.state());
        }
        // a, b: live; c is the third identical frame: frozen, withheld, Faulted; d still
        // frozen; e differs: sent, Running again.
        assert_eq!(sent, [1, 1, 0, 0, 1]);
        use ProcessState::{Faulted, Running};
        assert_eq!(states, [Running, Running, Faulted, Faulted, Running]);
        assert_eq!((cam.frozen().episodes, cam.frozen().withheld), (1, 2));
        assert_eq!(cam.sent(), 3);
        assert_eq!(out.frames[0].1.frame_index, 4, "the frame sent is e.png's");

        // With the check off the same folder sends every frame.
        let off = CameraParams {
            frozen_frames: 0,
            ..p
        };
        let mut cam = Camera::new(&off, &entry("file")).unwrap();
        for k in 0..5u64 {
            out.begin(k * 33_000_000);
            cam.step(Wake::Release, k * 33_000_000, &mut inbox, &mut out)
                .unwrap();
            assert_eq!(cam.state(), Running);
        }
        assert_eq!(cam.sent(), 5);
    }

    #[test]
    fn a_frozen_check_of_one_frame_and_sizes_beyond_the_camera_limits_are_refused() {
        use runtime::Validate;
        let p = CameraParams {
            frozen_frames: 1,
            ..CameraParams::default()
        };
        assert_eq!(
            p.validate_params(&entry("sim")).unwrap_err().key,
            "frozen_frames"
        );
        let p = CameraParams {
            width_px: 70_000,
            height_px: 70_000,
            ..CameraParams::default()
        };
        let e = p.validate_params(&entry("sim")).unwrap_err();
        assert_eq!(e.key, "width_px");
        assert!(e.to_string().contains("4096"), "{e}");
    }

    #[test]
    fn a_sim_camera_without_a_size_or_a_file_camera_without_a_path_is_refused() {
        use runtime::Validate;
        let p = CameraParams {
            width_px: 0,
            ..CameraParams::default()
        };
        assert_eq!(
            p.validate_params(&entry("sim")).unwrap_err().key,
            "width_px"
        );
        let e = CameraParams::default()
            .validate_params(&entry("file"))
            .unwrap_err();
        assert_eq!(e.key, "path");
        let e = CameraParams::default()
            .validate_params(&entry("webcam"))
            .unwrap_err();
        assert!(
            e.to_string().contains("\"sim\", \"device\" or \"file\""),
            "{e}"
        );
    }
}
