//! Every message that crosses shared memory in a deftgrip graph, and every service name.
//!
//! Rules that hold for every type here (DESIGN §2):
//!
//! - `#[repr(C)]`, [`ZeroCopySend`], an explicit versioned type name (`deftgrip.X.vN`) and a
//!   compile-time size/alignment assert. Bump `vN` whenever a layout changes: iceoryx2 refuses to
//!   connect ports whose type names differ, so two builds with different layouts never misread
//!   each other.
//! - Fixed capacity only: arrays, never `Vec`, `String` or `Box`.
//! - Enums cross shared memory as `u32` codes; [`codes`] has the checked conversions.
//! - Every message starts with a [`Stamp`]. Control messages (tactile, slip, commands, actuator
//!   state, arm) also carry a CRC-32C over all their bytes but the CRC field ([`Sealed`]).
//! - No padding anywhere: every type is [`bytemuck::Pod`], so the CRC covers defined bytes only.
//!
//! Frames are the exception to "fixed capacity": they are a `[u8]` slice payload with a
//! [`FrameHeader`] user header, written in place by the camera.

#![forbid(unsafe_code)]

pub mod codes;
mod messages;
mod registry;
pub mod service;

pub use codes::*;
pub use messages::*;
pub use registry::{AnyMessage, TYPE_NAMES};

/// Largest number of tactels one [`TactileSample`] carries (paper 001's hand 2 has 16).
pub const MAX_TACTELS: usize = 32;

/// Checks that every floating-point field of a message is finite.
pub trait Finite {
    /// `true` when no field is NaN or ±Inf.
    fn is_finite(&self) -> bool;
}

/// A message stamped per DESIGN §2.
pub trait Stamped {
    /// The stamp the message starts with.
    fn stamp(&self) -> &Stamp;
    /// Mutable access, used by the publishing port to fill `seq`, `publish_ns` and `source`.
    fn stamp_mut(&mut self) -> &mut Stamp;
}

/// A control message protected by a CRC-32C over its bytes (CRC field taken as zero).
pub trait Sealed: Stamped {
    /// Computes the CRC and stores it in the message.
    fn seal(&mut self);
    /// `true` when the stored CRC matches the message's bytes.
    fn crc_ok(&self) -> bool;
}

/// What the runtime's ports need of a fixed-size message: a stamp, a finiteness check, and the
/// CRC when it is a control message.
pub trait Message: Stamped + Finite + Copy + bytemuck::Pod + core::fmt::Debug + 'static {
    /// The iceoryx2 type name (`deftgrip.TactileSample.v1`), also the MCAP schema name.
    const TYPE_NAME: &'static str;
    /// `true` for control messages, which carry a CRC.
    const SEALED: bool;
    /// Stores the CRC of a control message; does nothing for others.
    fn seal_if_sealed(&mut self);
    /// `false` only for a control message whose CRC does not match.
    fn crc_valid(&self) -> bool;
    /// The message as an [`AnyMessage`].
    fn wrap(self) -> AnyMessage;
    /// The message `m` holds when it is of this type.
    fn unwrap(m: &AnyMessage) -> Option<Self>;
}

/// Slice-by-16 tables (16 KiB): a 176-byte tactile sample in tens of nanoseconds, where the
/// crate's default one-table, byte-at-a-time loop took about 400 ns on the 2-core VM of
/// `perf/results/` — twice per hop, sealed by the sender and checked by the receiver.
const CRC32C: crc::Crc<u32, crc::Table<16>> =
    crc::Crc::<u32, crc::Table<16>>::new(&crc::CRC_32_ISCSI);

/// CRC-32C (Castagnoli) of a byte string, the checksum of every [`Sealed`] message.
pub fn crc32c(bytes: &[u8]) -> u32 {
    CRC32C.checksum(bytes)
}
