//! Dynamixel Protocol 2.0 packets: framing, CRC-16, byte stuffing, instruction and status
//! packets (ROBOTIS e-Manual, "DYNAMIXEL Protocol 2.0", sections Instruction Packet, Status
//! Packet, Packet Process).
//!
//! ```text
//! FF FF FD 00 | ID | LEN_L LEN_H | INST | PARAM 1 … PARAM N | CRC_L CRC_H
//! ```
//!
//! `LEN` counts the bytes after it (instruction, stuffed parameters, CRC). Inside instruction
//! and parameters every `FF FF FD` is sent as `FF FF FD FD`; the length and the CRC are those of
//! the stuffed packet. A status packet has instruction `0x55` and an error byte before its
//! parameters.
//!
//! Encoding and parsing never allocate: packets are built into a caller's `Vec` that keeps its
//! capacity, parsed parameters land in a fixed array.

/// The three header bytes and the reserved byte.
pub const HEADER: [u8; 4] = [0xFF, 0xFF, 0xFD, 0x00];
/// Bytes before the instruction: header, reserved, ID, length.
pub const PREFIX_LEN: usize = 7;
/// The ID every device executes; no status packet comes back except for ping.
pub const BROADCAST_ID: u8 = 0xFE;
/// Largest device ID (0xFD and 0xFF are never IDs, they would look like a header).
pub const MAX_ID: u8 = 0xFC;
/// Largest unstuffed parameter block this crate sends or accepts. The T42 hand needs well under
/// 64 bytes; a longer packet is refused as a bad length rather than buffered.
pub const MAX_PARAMS: usize = 256;
/// Largest value of the length field accepted: every parameter stuffed (at most one extra byte
/// per three), the instruction, the error byte and the CRC.
pub const MAX_LENGTH_FIELD: usize = MAX_PARAMS + MAX_PARAMS / 3 + 4;

/// Instruction codes (e-Manual, Protocol 2.0, "Instruction").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Instruction {
    /// Is a device with this ID there? Answers model number and firmware.
    Ping = 0x01,
    /// Read `length` bytes from `address`.
    Read = 0x02,
    /// Write bytes at `address`.
    Write = 0x03,
    /// Reboot the device (clears hardware errors).
    Reboot = 0x08,
    /// The answer to an instruction.
    Status = 0x55,
    /// Read the same address range from several devices.
    SyncRead = 0x82,
    /// Write the same address range on several devices.
    SyncWrite = 0x83,
}

impl Instruction {
    /// The instruction with this code, if this crate knows it.
    pub fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            0x01 => Instruction::Ping,
            0x02 => Instruction::Read,
            0x03 => Instruction::Write,
            0x08 => Instruction::Reboot,
            0x55 => Instruction::Status,
            0x82 => Instruction::SyncRead,
            0x83 => Instruction::SyncWrite,
            _ => return None,
        })
    }
}

/// The CRC-16 table of the ROBOTIS CRC calculation code (polynomial 0x8005, no reflection,
/// initial value 0): entry `i` is the CRC of the single byte `i`.
const CRC_TABLE: [u16; 256] = {
    let mut table = [0u16; 256];
    let mut i = 0;
    while i < 256 {
        let mut crc = (i as u16) << 8;
        let mut bit = 0;
        while bit < 8 {
            crc = if crc & 0x8000 != 0 {
                (crc << 1) ^ 0x8005
            } else {
                crc << 1
            };
            bit += 1;
        }
        table[i] = crc;
        i += 1;
    }
    table
};

/// CRC-16 of Protocol 2.0 over `bytes` (from the first header byte to the last parameter).
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc: u16 = 0;
    for &b in bytes {
        let i = (((crc >> 8) as u8) ^ b) as usize;
        crc = (crc << 8) ^ CRC_TABLE[i];
    }
    crc
}

/// Why bytes are not a packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ParseError {
    /// More bytes are needed; nothing is wrong yet.
    #[error("incomplete packet: {needed} more bytes needed")]
    Incomplete {
        /// Bytes still missing (at least this many).
        needed: usize,
    },
    /// No header in the bytes; they can be dropped.
    #[error("no packet header in {skipped} bytes")]
    NoHeader {
        /// Bytes that can be dropped.
        skipped: usize,
    },
    /// The length field is too small for the packet kind or larger than this crate accepts.
    #[error("bad length field {length} (accepted: {min}–{MAX_LENGTH_FIELD})")]
    BadLength {
        /// The length field read.
        length: usize,
        /// Smallest length for this packet kind.
        min: usize,
    },
    /// The CRC does not match the bytes.
    #[error("CRC mismatch: packet says {received:#06x}, bytes give {computed:#06x}")]
    BadCrc {
        /// The CRC in the packet.
        received: u16,
        /// The CRC of the bytes received.
        computed: u16,
    },
    /// The stuffed body holds more parameters than [`MAX_PARAMS`].
    #[error("packet has more than {MAX_PARAMS} parameter bytes")]
    TooLong,
    /// A status packet was expected and another instruction came.
    #[error("expected a status packet (0x55), got instruction {0:#04x}")]
    NotStatus(u8),
}

/// A parsed packet: ID, instruction code and unstuffed parameters.
#[derive(Clone, Copy)]
pub struct Packet {
    /// Device ID.
    pub id: u8,
    /// Instruction code (0x55 for a status packet).
    pub instruction: u8,
    len: usize,
    params: [u8; MAX_PARAMS],
}

impl core::fmt::Debug for Packet {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Packet")
            .field("id", &self.id)
            .field("instruction", &format_args!("{:#04x}", self.instruction))
            .field("params", &self.params())
            .finish()
    }
}

impl Packet {
    /// The unstuffed parameters (for a status packet the first one is the error byte).
    pub fn params(&self) -> &[u8] {
        &self.params[..self.len]
    }
}

/// The error byte of a status packet (e-Manual, Protocol 2.0, "Error").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StatusError(pub u8);

impl StatusError {
    /// Bit 7: the device has a hardware error; read Hardware Error Status to see which.
    pub const ALERT: u8 = 0x80;

    /// Whether the alert bit is set.
    pub fn alert(self) -> bool {
        self.0 & Self::ALERT != 0
    }

    /// The error number (bits 0–6), 0 when the instruction was processed.
    pub fn number(self) -> u8 {
        self.0 & 0x7F
    }

    /// Name of the error number.
    pub fn name(self) -> &'static str {
        match self.number() {
            0 => "none",
            0x01 => "Result Fail",
            0x02 => "Instruction Error",
            0x03 => "CRC Error",
            0x04 => "Data Range Error",
            0x05 => "Data Length Error",
            0x06 => "Data Limit Error",
            0x07 => "Access Error",
            _ => "unknown error",
        }
    }
}

/// A parsed status packet.
#[derive(Debug, Clone, Copy)]
pub struct Status {
    /// ID of the device that answered.
    pub id: u8,
    /// Its error byte.
    pub error: StatusError,
    packet: Packet,
}

impl Status {
    /// The parameters after the error byte (the data read, ping's model and firmware).
    pub fn data(&self) -> &[u8] {
        &self.packet.params()[1..]
    }
}

/// Appends `bytes` to `out`, stuffing `FF FF FD` → `FF FF FD FD`. `region_start` is the index
/// in `out` where the stuffed region (instruction onward) begins.
fn push_stuffed(out: &mut Vec<u8>, region_start: usize, bytes: &[u8]) {
    for &b in bytes {
        out.push(b);
        let n = out.len();
        if n - region_start >= 3 && out[n - 3..] == [0xFF, 0xFF, 0xFD] {
            out.push(0xFD);
        }
    }
}

/// Builds a packet with `instruction` and `params` for device `id` into `out` (cleared first).
/// For a status packet pass the error byte as the first parameter.
pub fn encode(out: &mut Vec<u8>, id: u8, instruction: u8, params: &[&[u8]]) {
    out.clear();
    out.extend_from_slice(&HEADER);
    out.push(id);
    out.extend_from_slice(&[0, 0]);
    out.push(instruction);
    for p in params {
        push_stuffed(out, PREFIX_LEN, p);
    }
    let length = (out.len() - PREFIX_LEN + 2) as u16;
    out[5..7].copy_from_slice(&length.to_le_bytes());
    let crc = crc16(out);
    out.extend_from_slice(&crc.to_le_bytes());
}

/// Parses the first packet in `bytes`. Returns it with the number of bytes it took (including
/// any garbage before its header). A packet with a bad CRC or length is refused; the caller
/// drops one byte and looks for the next header.
pub fn parse(bytes: &[u8]) -> Result<(Packet, usize), ParseError> {
    let Some(start) = find_header(bytes) else {
        // Keep a possible partial header at the end.
        let keep = partial_header_suffix(bytes);
        return Err(if keep == bytes.len() && !bytes.is_empty() {
            ParseError::Incomplete {
                needed: PREFIX_LEN + 3 - bytes.len(),
            }
        } else if bytes.is_empty() {
            ParseError::Incomplete {
                needed: PREFIX_LEN + 3,
            }
        } else {
            ParseError::NoHeader {
                skipped: bytes.len() - keep,
            }
        });
    };
    if start > 0 {
        // Let the caller drop the garbage first, so `consumed` stays simple to reason about.
        return Err(ParseError::NoHeader { skipped: start });
    }
    if bytes.len() < PREFIX_LEN {
        return Err(ParseError::Incomplete {
            needed: PREFIX_LEN - bytes.len(),
        });
    }
    let id = bytes[4];
    let length = u16::from_le_bytes([bytes[5], bytes[6]]) as usize;
    // Instruction + CRC at least.
    if !(3..=MAX_LENGTH_FIELD).contains(&length) {
        return Err(ParseError::BadLength { length, min: 3 });
    }
    let total = PREFIX_LEN + length;
    if bytes.len() < total {
        return Err(ParseError::Incomplete {
            needed: total - bytes.len(),
        });
    }
    let received = u16::from_le_bytes([bytes[total - 2], bytes[total - 1]]);
    let computed = crc16(&bytes[..total - 2]);
    if received != computed {
        return Err(ParseError::BadCrc { received, computed });
    }
    let instruction = bytes[PREFIX_LEN];
    let body = &bytes[PREFIX_LEN + 1..total - 2];
    let mut packet = Packet {
        id,
        instruction,
        len: 0,
        params: [0; MAX_PARAMS],
    };
    // Unstuff: drop the FD after every FF FF FD (e-Manual, "Processing Order of Reception").
    // The instruction byte is part of the stuffed region, so the pattern may start with it.
    let mut window: [u8; 3] = [0, 0, instruction];
    for &b in body {
        if window == [0xFF, 0xFF, 0xFD] && b == 0xFD {
            window = [0, 0, 0];
            continue;
        }
        if packet.len == MAX_PARAMS {
            return Err(ParseError::TooLong);
        }
        packet.params[packet.len] = b;
        packet.len += 1;
        window = [window[1], window[2], b];
    }
    Ok((packet, total))
}

/// Parses the first packet in `bytes` as a status packet.
pub fn parse_status(bytes: &[u8]) -> Result<(Status, usize), ParseError> {
    let (packet, used) = parse(bytes)?;
    if packet.instruction != Instruction::Status as u8 {
        return Err(ParseError::NotStatus(packet.instruction));
    }
    if packet.len == 0 {
        // Instruction, error and CRC: the length field was 3, one too short.
        return Err(ParseError::BadLength { length: 3, min: 4 });
    }
    Ok((
        Status {
            id: packet.id,
            error: StatusError(packet.params[0]),
            packet,
        },
        used,
    ))
}

fn find_header(bytes: &[u8]) -> Option<usize> {
    bytes.windows(4).position(|w| w == HEADER)
}

/// Length of the longest suffix of `bytes` that is a prefix of the header.
fn partial_header_suffix(bytes: &[u8]) -> usize {
    (1..=3.min(bytes.len()))
        .rev()
        .find(|&k| bytes[bytes.len() - k..] == HEADER[..k])
        .unwrap_or(0)
}

/// Parameters of a Read: address and length, little endian.
pub fn read_params(address: u16, length: u16) -> [u8; 4] {
    let [a0, a1] = address.to_le_bytes();
    let [l0, l1] = length.to_le_bytes();
    [a0, a1, l0, l1]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packet(id: u8, inst: Instruction, params: &[&[u8]]) -> Vec<u8> {
        let mut out = Vec::new();
        encode(&mut out, id, inst as u8, params);
        out
    }

    // The byte sequences below are copied from the ROBOTIS e-Manual, "DYNAMIXEL Protocol 2.0",
    // section "Instruction Details" (XM430-W210 examples).

    #[test]
    fn ping_matches_the_manual_example() {
        // e-Manual Protocol 2.0, Ping, Example 1: Ping Instruction Packet for ID 1.
        assert_eq!(
            packet(1, Instruction::Ping, &[]),
            [0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E]
        );
        // Example 2: broadcast ping.
        assert_eq!(
            packet(0xFE, Instruction::Ping, &[]),
            [0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x03, 0x00, 0x01, 0x31, 0x42]
        );
    }

    #[test]
    fn ping_status_of_an_xm430_parses_to_model_1030_firmware_38() {
        // e-Manual Protocol 2.0, Ping, Example 1: ID 1 Status Packet.
        let bytes = [
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x65, 0x5D,
        ];
        let (status, used) = parse_status(&bytes).unwrap();
        assert_eq!(used, bytes.len());
        assert_eq!(status.id, 1);
        assert_eq!(status.error, StatusError(0));
        assert_eq!(
            u16::from_le_bytes([status.data()[0], status.data()[1]]),
            1030
        );
        assert_eq!(status.data()[2], 38);
        // And encoding the same status reproduces the manual's bytes, CRC 0x5D65 included.
        assert_eq!(
            packet(1, Instruction::Status, &[&[0x00, 0x06, 0x04, 0x26]]),
            bytes
        );
        // Example 2: ID 2's answer differs only in ID and CRC.
        let id2 = [
            0xFF, 0xFF, 0xFD, 0x00, 0x02, 0x07, 0x00, 0x55, 0x00, 0x06, 0x04, 0x26, 0x6F, 0x6D,
        ];
        assert_eq!(parse_status(&id2).unwrap().0.id, 2);
    }

    #[test]
    fn read_present_position_matches_the_manual_example() {
        // e-Manual Protocol 2.0, Read, Example: Present Position (132, 4 bytes) of ID 1.
        assert_eq!(
            packet(1, Instruction::Read, &[&read_params(132, 4)]),
            [
                0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x07, 0x00, 0x02, 0x84, 0x00, 0x04, 0x00, 0x1D, 0x15
            ]
        );
        // ID 1 Status Packet: 166 (0x000000A6).
        let answer = [
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x08, 0x00, 0x55, 0x00, 0xA6, 0x00, 0x00, 0x00, 0x8C,
            0xC0,
        ];
        let (status, _) = parse_status(&answer).unwrap();
        assert_eq!(status.data(), &[0xA6, 0, 0, 0]);
        assert_eq!(i32::from_le_bytes(status.data().try_into().unwrap()), 166);
    }

    #[test]
    fn write_goal_position_matches_the_manual_example() {
        // e-Manual Protocol 2.0, Write, Example: 512 to Goal Position (116, 4 bytes) of ID 1.
        assert_eq!(
            packet(
                1,
                Instruction::Write,
                &[&116u16.to_le_bytes(), &512u32.to_le_bytes()]
            ),
            [
                0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x09, 0x00, 0x03, 0x74, 0x00, 0x00, 0x02, 0x00, 0x00,
                0xCA, 0x89
            ]
        );
        // ID 1 Status Packet: no error, no data.
        let (status, _) = parse_status(&[
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x04, 0x00, 0x55, 0x00, 0xA1, 0x0C,
        ])
        .unwrap();
        assert_eq!(status.error.number(), 0);
        assert!(status.data().is_empty());
    }

    #[test]
    fn sync_read_and_sync_write_match_the_manual_examples() {
        // e-Manual Protocol 2.0, Sync Read, Example: Present Position of IDs 1 and 2.
        assert_eq!(
            packet(
                BROADCAST_ID,
                Instruction::SyncRead,
                &[&read_params(132, 4), &[1, 2]]
            ),
            [
                0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x09, 0x00, 0x82, 0x84, 0x00, 0x04, 0x00, 0x01, 0x02,
                0xCE, 0xFA
            ]
        );
        // ID 2 Status Packet: 2079 (0x0000081F).
        let id2 = [
            0xFF, 0xFF, 0xFD, 0x00, 0x02, 0x08, 0x00, 0x55, 0x00, 0x1F, 0x08, 0x00, 0x00, 0xBA,
            0xBE,
        ];
        let (status, _) = parse_status(&id2).unwrap();
        assert_eq!(
            (
                status.id,
                i32::from_le_bytes(status.data().try_into().unwrap())
            ),
            (2, 2079)
        );
        // e-Manual Protocol 2.0, Sync Write, Example: Goal Position 150 to ID 1, 170 to ID 2.
        assert_eq!(
            packet(
                BROADCAST_ID,
                Instruction::SyncWrite,
                &[
                    &read_params(116, 4),
                    &[1],
                    &150u32.to_le_bytes(),
                    &[2],
                    &170u32.to_le_bytes()
                ]
            ),
            [
                0xFF, 0xFF, 0xFD, 0x00, 0xFE, 0x11, 0x00, 0x83, 0x74, 0x00, 0x04, 0x00, 0x01, 0x96,
                0x00, 0x00, 0x00, 0x02, 0xAA, 0x00, 0x00, 0x00, 0x82, 0x87
            ]
        );
    }

    #[test]
    fn crc_table_starts_like_the_robotis_table() {
        // First entries of the table in the e-Manual's CRC calculation code.
        assert_eq!(&CRC_TABLE[..4], &[0x0000, 0x8005, 0x800F, 0x000A]);
        assert_eq!(CRC_TABLE[255], 0x0202);
    }

    #[test]
    fn header_pattern_in_the_parameters_is_stuffed_and_unstuffed() {
        // Writing FF FF FD 07 at address 0x0010: the parameters contain the header pattern.
        let bytes = packet(
            1,
            Instruction::Write,
            &[&[0x10, 0x00, 0xFF, 0xFF, 0xFD, 0x07]],
        );
        // One FD inserted after FF FF FD; length counts the stuffed body: 1 + 7 + 2 = 10.
        assert_eq!(&bytes[..7], &[0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x0A, 0x00]);
        assert_eq!(
            &bytes[7..15],
            &[0x03, 0x10, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x07]
        );
        // The CRC is that of the stuffed packet.
        assert_eq!(
            u16::from_le_bytes([bytes[15], bytes[16]]),
            crc16(&bytes[..15])
        );
        let (p, used) = parse(&bytes).unwrap();
        assert_eq!(used, bytes.len());
        assert_eq!(p.params(), &[0x10, 0x00, 0xFF, 0xFF, 0xFD, 0x07]);
    }

    #[test]
    fn an_existing_stuffed_pattern_gets_one_more_fd() {
        // "If FF FF FD already exists, add a 0xFD to change it to FF FF FD FD": the data
        // FF FF FD FD goes on the wire as FF FF FD FD FD and comes back as it was.
        let data = [0xFF, 0xFF, 0xFD, 0xFD];
        let bytes = packet(3, Instruction::Write, &[&[0x20, 0x00], &data]);
        assert_eq!(&bytes[10..15], &[0xFF, 0xFF, 0xFD, 0xFD, 0xFD]);
        assert_eq!(&parse(&bytes).unwrap().0.params()[2..], &data);
    }

    #[test]
    fn a_flipped_bit_anywhere_is_rejected() {
        let good = [
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x08, 0x00, 0x55, 0x00, 0xA6, 0x00, 0x00, 0x00, 0x8C,
            0xC0,
        ];
        for i in 4..good.len() {
            let mut bad = good;
            bad[i] ^= 0x01;
            assert!(
                parse_status(&bad).is_err(),
                "flipped bit in byte {i} was accepted"
            );
        }
        let mut bad = good;
        bad[13] = 0x8D;
        assert_eq!(
            parse_status(&bad).unwrap_err(),
            ParseError::BadCrc {
                received: 0xC08D,
                computed: 0xC08C
            }
        );
    }

    #[test]
    fn truncated_and_mis_sized_packets_are_refused() {
        let good = [
            0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x08, 0x00, 0x55, 0x00, 0xA6, 0x00, 0x00, 0x00, 0x8C,
            0xC0,
        ];
        // Truncated: asks for the missing bytes, never returns a packet.
        for n in 0..good.len() {
            assert!(
                matches!(parse_status(&good[..n]), Err(ParseError::Incomplete { .. })),
                "accepted {n} bytes"
            );
        }
        assert_eq!(
            parse_status(&good[..12]).unwrap_err(),
            ParseError::Incomplete { needed: 3 }
        );
        // A length field below 3 cannot hold instruction and CRC.
        let mut short = good;
        short[5] = 0x02;
        assert_eq!(
            parse(&short).unwrap_err(),
            ParseError::BadLength { length: 2, min: 3 }
        );
        // A huge length is refused at once instead of waiting for 65 kB.
        let mut huge = good;
        huge[6] = 0xFF;
        assert!(matches!(
            parse(&huge).unwrap_err(),
            ParseError::BadLength { .. }
        ));
        // A status packet without its error byte (length 3) is refused.
        let bare = packet(1, Instruction::Status, &[]);
        assert_eq!(
            parse_status(&bare).unwrap_err(),
            ParseError::BadLength { length: 3, min: 4 }
        );
    }

    #[test]
    fn garbage_before_a_header_is_reported_for_skipping() {
        let mut bytes = vec![0x00, 0x13, 0xFF];
        bytes.extend_from_slice(&packet(1, Instruction::Ping, &[]));
        assert_eq!(
            parse(&bytes).unwrap_err(),
            ParseError::NoHeader { skipped: 3 }
        );
        assert_eq!(parse(&bytes[3..]).unwrap().0.instruction, 0x01);
        // A partial header at the end is kept.
        assert_eq!(
            parse(&[0x00, 0x01, 0xFF, 0xFF]).unwrap_err(),
            ParseError::NoHeader { skipped: 2 }
        );
    }

    #[test]
    fn status_error_byte_names_the_error_and_the_alert() {
        let e = StatusError(0x84);
        assert!(e.alert());
        assert_eq!(e.number(), 4);
        assert_eq!(e.name(), "Data Range Error");
        assert!(!StatusError(0x07).alert());
    }

    /// A runner of `CASES` cases from a fixed seed: the same inputs on every run.
    fn seeded(seed: u8) -> proptest::test_runner::TestRunner {
        use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};
        TestRunner::new_with_rng(
            Config::with_cases(CASES),
            TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
        )
    }

    /// Cases of each seeded property test.
    const CASES: u32 = 10_000;

    /// Arbitrary bytes, and arbitrary bytes after a valid header: the status parser returns,
    /// never panics, and what it accepts stays inside the bytes it was given.
    #[test]
    fn the_status_parser_holds_on_10000_seeded_byte_strings() {
        use proptest::prelude::*;
        use std::sync::atomic::{AtomicU64, Ordering};
        let cases = AtomicU64::new(0);
        let bytes = (
            any::<bool>(),
            proptest::collection::vec(any::<u8>(), 0..600),
        )
            .prop_map(|(with_header, tail)| {
                let mut b = if with_header {
                    HEADER.to_vec()
                } else {
                    Vec::new()
                };
                b.extend_from_slice(&tail);
                b
            });
        seeded(3)
            .run(&bytes, |b| {
                cases.fetch_add(1, Ordering::Relaxed);
                if let Ok((status, used)) = parse_status(&b) {
                    prop_assert!(used <= b.len());
                    prop_assert!(status.data().len() < MAX_PARAMS);
                }
                Ok(())
            })
            .unwrap();
        assert!(cases.load(Ordering::Relaxed) >= u64::from(CASES));
    }

    /// Every status packet a servo can send parses back to its ID, error byte and data, and
    /// the same packet with one bit flipped anywhere is refused (CRC-16 catches every
    /// single-bit error; a flipped header or length is no packet).
    #[test]
    fn status_packets_survive_encode_and_parse_and_a_flipped_bit_is_refused_10000_seeded() {
        use proptest::prelude::*;
        use std::sync::atomic::{AtomicU64, Ordering};
        let cases = AtomicU64::new(0);
        let status = (
            0u8..=MAX_ID,
            any::<u8>(),
            proptest::collection::vec(any::<u8>(), 0..MAX_PARAMS - 1),
            any::<proptest::sample::Index>(),
            0u8..8,
        );
        seeded(5)
            .run(&status, |(id, error, data, at, bit)| {
                cases.fetch_add(1, Ordering::Relaxed);
                let bytes = packet(id, Instruction::Status, &[&[error], &data]);
                let (s, used) = parse_status(&bytes)
                    .map_err(|e| TestCaseError::fail(format!("{bytes:02x?} refused: {e}")))?;
                prop_assert_eq!(used, bytes.len());
                prop_assert_eq!((s.id, s.error.0), (id, error));
                prop_assert_eq!(s.data(), &data[..]);
                let mut flipped = bytes.clone();
                flipped[at.index(bytes.len())] ^= 1 << bit;
                prop_assert!(
                    parse_status(&flipped).is_err(),
                    "a flipped bit was accepted: {flipped:02x?}"
                );
                Ok(())
            })
            .unwrap();
        assert!(cases.load(Ordering::Relaxed) >= u64::from(CASES));
    }

    proptest::proptest! {
        #[test]
        fn any_parameters_survive_encode_and_parse(id in 0u8..=MAX_ID, params in proptest::collection::vec(proptest::num::u8::ANY, 0..MAX_PARAMS)) {
            let bytes = packet(id, Instruction::Write, &[&params]);
            let (p, used) = parse(&bytes).unwrap();
            proptest::prop_assert_eq!(used, bytes.len());
            proptest::prop_assert_eq!(p.id, id);
            proptest::prop_assert_eq!(p.params(), &params[..]);
        }
    }
}
