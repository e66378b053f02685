//! Crafted recordings: lengths that lie, sizes that disagree, records cut short. Each is
//! refused with the file, the byte offset and the limit broken, before anything is allocated
//! from the lie; a file cut off at the end (a record running past the end of a file without
//! its footer, whatever length it declares) is still read up to its last complete record.

mod support;

use std::path::{Path, PathBuf};

use recording::read::{self, FileInfo, ReadError};
use support::{Largest, op};

#[global_allocator]
static ALLOC: Largest = Largest::new();

/// No single allocation of a crafted file's read may exceed this: the file itself is a few
/// hundred bytes, and the largest buffer the reader makes for it is a copy of one of its
/// records or a chunk's declared (and checked) contents.
const SMALL_BYTES: usize = 1 << 20;

fn write(dir: &Path, bytes: &[u8]) -> PathBuf {
    let path = dir.join("crafted.mcap");
    std::fs::write(&path, bytes).unwrap();
    path
}

/// Reads `bytes` as a file, counting every message; the read's result and its largest
/// allocation.
fn read(bytes: &[u8]) -> (Result<(FileInfo, u64), ReadError>, usize) {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), bytes);
    ALLOC.reset();
    let mut n = 0u64;
    let got = read::read_file(&path, |_| -> Result<(), ReadError> {
        n += 1;
        Ok(())
    })
    .map(|r| (r.unwrap(), n));
    (got, ALLOC.get())
}

fn refused(bytes: &[u8]) -> String {
    let (got, largest) = read(bytes);
    let e = match got {
        Ok((info, n)) => panic!("read {n} messages, stopped {:?}: not refused", info.stopped),
        Err(e) => e.to_string(),
    };
    assert!(
        largest < SMALL_BYTES,
        "largest allocation {largest} bytes for a {}-byte file ({e})",
        bytes.len()
    );
    e
}

/// A schema, a channel of it on topic `t` and one message on it, as records.
fn one_message() -> Vec<u8> {
    let mut r = support::schema(1, "s", b"{}");
    r.extend(support::channel(1, 1, "t"));
    r.extend(support::message(1, 1, 1, b"{}"));
    r
}

/// The magic, the header, one message, then a metadata record declaring `len` bytes and 64
/// bytes after it; the offset of the metadata record.
fn lying_record(len: u64) -> (Vec<u8>, usize) {
    let mut f = support::file_start();
    f.extend(one_message());
    let offset = f.len();
    f.extend(support::record_declaring(op::METADATA, len, &[0u8; 64]));
    (f, offset)
}

/// Reads `bytes`, which must be a file cut off at byte `offset`: the messages before it, the
/// reason the read stopped, and no allocation from the declared length.
fn cut_off_at(bytes: &[u8], offset: usize) -> (u64, String) {
    let (got, largest) = read(bytes);
    let (info, n) = got.unwrap_or_else(|e| panic!("refused, not read up to its cut: {e}"));
    assert!(!info.complete);
    assert!(largest < SMALL_BYTES, "largest allocation {largest} bytes");
    let why = info.stopped.expect("a cut-off file says where it stopped");
    assert!(why.contains(&format!("byte {offset}")), "{why}");
    (n, why)
}

#[test]
fn a_record_length_of_2_pow_40_at_the_end_of_a_file_is_where_it_was_cut() {
    let (f, offset) = lying_record(1 << 40);
    let (n, why) = cut_off_at(&f, offset);
    assert_eq!(n, 1, "the message before the cut");
    assert!(why.contains("metadata record"), "{why}");
    assert!(why.contains("1099511627776"), "{why}");
}

#[test]
fn a_record_length_of_2_pow_63_at_the_end_of_a_file_is_where_it_was_cut() {
    let (f, offset) = lying_record(1 << 63);
    let (n, why) = cut_off_at(&f, offset);
    assert_eq!(n, 1, "the message before the cut");
    assert!(why.contains("9223372036854775808"), "{why}");
}

#[test]
fn a_chunk_a_killed_writer_left_unfinished_is_where_the_file_was_cut() {
    // Its length is still the writer's placeholder, u64::MAX, and what follows are the
    // complete records written into it so far.
    let mut f = support::file_start();
    let mut first = one_message();
    first.extend(support::message(1, 2, 2, b"{}"));
    f.extend(support::chunk("", first.len() as u64, &first));
    let offset = f.len();
    f.extend(support::unfinished_chunk(&support::message(1, 3, 3, b"{}")));
    let (n, why) = cut_off_at(&f, offset);
    assert_eq!(n, 2, "the messages of the finished chunk");
    assert!(why.contains("chunk"), "{why}");
    assert!(why.contains(&u64::MAX.to_string()), "{why}");
}

#[test]
fn a_huge_record_length_followed_by_valid_records_of_a_closed_file_is_refused() {
    // The file ends in its footer and magic: its writer closed it, so nothing was cut.
    for len in [1u64 << 40, 1 << 63] {
        let mut f = support::file_start();
        let offset = f.len();
        f.extend(support::record_declaring(op::METADATA, len, &one_message()));
        f.extend(support::message(1, 2, 2, b"{}"));
        f.extend(support::file_end());
        let e = refused(&f);
        assert!(e.contains("crafted.mcap"), "{e}");
        assert!(
            e.contains(&format!(
                "the metadata record at byte {offset}: it declares {len} bytes"
            )),
            "{e}"
        );
        assert!(
            e.contains(&recording::limits::MAX_RECORD_BYTES.to_string()),
            "{e}"
        );
    }
}

#[test]
fn a_record_within_the_file_longer_than_the_limit_is_refused_without_a_copy() {
    // One byte above the limit, and the file holds it all (and no footer).
    let len = recording::limits::MAX_RECORD_BYTES + 1;
    let mut f = support::file_start();
    let offset = f.len();
    f.extend(support::record_declaring(op::METADATA, len, &[]));
    f.resize(f.len() + len as usize + 64, 0);
    ALLOC.reset();
    let got = read::read_bytes(
        Path::new("crafted.mcap"),
        &f,
        |_| -> Result<(), ReadError> { Ok(()) },
    );
    let largest = ALLOC.get();
    let e = match got {
        Ok(r) => panic!("not refused: stopped {:?}", r.unwrap().stopped),
        Err(e) => e.to_string(),
    };
    assert!(largest < SMALL_BYTES, "largest allocation {largest} bytes");
    assert!(e.contains(&format!("byte {offset}")), "{e}");
    assert!(e.contains(&format!("it declares {len} bytes")), "{e}");
    assert!(
        e.contains(&recording::limits::MAX_RECORD_BYTES.to_string()),
        "{e}"
    );
}

#[test]
fn a_record_inside_a_chunk_declaring_2_pow_40_bytes_before_valid_records_is_refused() {
    // The chunk is complete and within the file; the record lies about its length in it.
    let mut inner = support::record_declaring(op::MESSAGE, 1 << 40, &[0u8; 22]);
    inner.extend(one_message());
    let mut f = support::file_start();
    let offset = f.len();
    f.extend(support::chunk("", inner.len() as u64, &inner));
    f.extend(support::message(1, 2, 2, b"{}"));
    let e = refused(&f);
    assert!(e.contains(&format!("byte {offset}")), "{e}");
    assert!(e.contains("record 0 of the chunk"), "{e}");
    assert!(e.contains("1099511627776"), "{e}");
}

#[test]
fn a_chunk_declaring_a_huge_uncompressed_size_is_refused_before_decompressing() {
    let mut f = support::file_start();
    let offset = f.len();
    let inner = support::message(1, 1, 1, b"{}");
    f.extend(support::chunk(
        "zstd",
        1 << 40,
        &support::zstd_raw_frame(&inner, inner.len() as u8),
    ));
    let e = refused(&f);
    assert!(e.contains(&format!("byte {offset}")), "{e}");
    assert!(e.contains("1099511627776"), "{e}");
}

#[test]
fn a_record_inside_a_zstd_chunk_declaring_2_pow_40_bytes_is_refused() {
    let mut inner = support::record_declaring(op::MESSAGE, 1 << 40, &[0u8; 22]);
    inner.truncate(31);
    let mut f = support::file_start();
    let offset = f.len();
    f.extend(support::chunk(
        "zstd",
        inner.len() as u64,
        &support::zstd_raw_frame(&inner, inner.len() as u8),
    ));
    let e = refused(&f);
    assert!(e.contains(&format!("byte {offset}")), "{e}");
}

#[test]
fn a_zstd_frame_whose_content_size_disagrees_with_its_chunk_is_refused() {
    let mut inner = support::schema(1, "s", b"{}");
    inner.extend(support::channel(1, 1, "t"));
    inner.extend(support::message(1, 1, 1, b"{}"));
    let mut f = support::file_start();
    f.extend(support::chunk(
        "zstd",
        inner.len() as u64,
        &support::zstd_raw_frame(&inner, inner.len() as u8 - 1),
    ));
    let e = refused(&f);
    assert!(e.contains("zstd"), "{e}");
    assert!(e.contains(&inner.len().to_string()), "{e}");
}

#[test]
fn a_string_length_of_4_gib_in_a_schema_is_refused_before_it_is_reserved() {
    let mut body = 1u16.to_le_bytes().to_vec();
    body.extend(u32::MAX.to_le_bytes());
    body.extend_from_slice(b"name");
    let mut f = support::file_start();
    let offset = f.len();
    f.extend(support::record(op::SCHEMA, &body));
    let e = refused(&f);
    assert!(e.contains(&format!("byte {offset}")), "{e}");
    assert!(e.contains("4294967295"), "{e}");
}

#[test]
fn an_attachment_too_short_for_its_crc_is_refused_not_a_panic() {
    // log time, create time, name, media type, data length: then no data and no CRC.
    let mut body = Vec::new();
    body.extend(0u64.to_le_bytes());
    body.extend(0u64.to_le_bytes());
    body.extend(support::string(b"graph.toml"));
    body.extend(support::string(b"text/plain"));
    body.extend(0u64.to_le_bytes());
    let mut f = support::file_start();
    f.extend(support::record(op::ATTACHMENT, &body));
    let e = refused(&f);
    assert!(e.contains("attachment"), "{e}");
}

#[test]
fn a_message_on_a_channel_never_declared_is_refused() {
    let mut f = support::file_start();
    f.extend(support::message(7, 1, 1, b"{}"));
    let e = refused(&f);
    assert!(e.contains("channel 7"), "{e}");
}

#[test]
fn a_file_cut_in_its_last_record_is_read_up_to_it_and_says_where() {
    let mut f = support::file_start();
    f.extend(support::schema(1, "s", b"{}"));
    f.extend(support::channel(1, 1, "t"));
    f.extend(support::message(1, 1, 1, b"{\"a\":1}"));
    let cut_at = f.len();
    f.extend(support::message(1, 2, 2, b"{\"a\":2}"));
    f.truncate(f.len() - 3);
    let (got, largest) = read(&f);
    let (info, n) = got.unwrap();
    assert_eq!(n, 1, "the complete message, not the cut one");
    let why = info.stopped.unwrap();
    assert!(why.contains(&format!("byte {cut_at}")), "{why}");
    assert!(!info.complete);
    assert!(largest < SMALL_BYTES, "{largest}");
}

#[test]
fn empty_chunks_hold_no_records_and_are_no_error() {
    let mut f = support::file_start();
    f.extend(support::chunk("zstd", 0, &[]));
    f.extend(support::chunk("", 0, &[]));
    let mut inner = support::schema(1, "s", b"{}");
    inner.extend(support::channel(1, 1, "t"));
    inner.extend(support::message(1, 1, 1, b"{}"));
    f.extend(support::chunk("", inner.len() as u64, &inner));
    let (got, _) = read(&f);
    let (info, n) = got.unwrap();
    assert_eq!((n, info.per_topic["t"]), (1, 1));
}
