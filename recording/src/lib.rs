//! MCAP recording and reading of deftgrip's messages and frames, shared by the recorder process
//! (which writes), `deftgrip replay` and `deftgrip delays` (which read), and the camera's and
//! the tactile sampler's file backends (which play a recording back). No process wiring and no
//! shared memory: a crate that reads a recording links only this.
//!
//! - [`encode`]: camera frames as `foxglove.CompressedImage` (PNG or JPEG through OpenCV's
//!   imgcodecs, [`encode::encode_compressed_frame`]) or `foxglove.RawImage`, every other
//!   message as JSON with a JSON schema named after its deftgrip type
//!   (`deftgrip.TactileSample.v1`), carrying its stamp, every field, and its exact bytes (`raw`,
//!   base64). JSON rather than protobuf: one encoding for every channel, schemas derived from
//!   the messages themselves, no descriptor sets to build, and Foxglove reads both image
//!   schemas in JSON with base64 data (zstd chunks take back most of base64's third).
//! - [`writer`]: one recording session as numbered files with small chunks, a new file after a
//!   size or a duration, the summary section and the session's loss counters on close.
//! - [`read`]: reads a file (or what a SIGKILL left of one, up to its last complete chunk) back
//!   into messages and frames (raw or compressed: both give the pixels as they crossed shared
//!   memory).
//! - [`limits`]: the largest frame, message, record and chunk a recording holds, and the
//!   check of a frame header against the camera's limits: what a reader accepts before it
//!   allocates.
//! - [`stats`]: the losses counted per topic and per publisher from the sequence numbers.

#![forbid(unsafe_code)]

pub mod encode;
pub mod limits;
pub mod read;
pub mod stats;
pub mod writer;
