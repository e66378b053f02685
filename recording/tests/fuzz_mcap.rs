//! Seeded fuzzing of the MCAP reader: 20 000 arbitrary byte strings and 50 000 mutations of
//! small real recordings (zstd and uncompressed chunks, raw, PNG and JPEG frames), each read
//! with every message decoded as the replay decodes it. No input may panic, and no single
//! allocation may exceed [`BOUND`].

mod support;

use std::cell::RefCell;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::time::Instant;

use proptest::collection::vec;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use recording::read::{self, ReadError, RecordedMessage};
use shm_types::TactileSample;
use support::Largest;

#[global_allocator]
static ALLOC: Largest = Largest::new();

/// The largest single allocation allowed while reading any input: 64 MiB, above
/// `recording::limits::MAX_RECORD_BYTES` (about 53 MiB), the most the reader reserves for one
/// record or one chunk's records whatever the file declares. The inputs here are at most a
/// few tens of KiB, so anything near this bound is an allocation made from a declared length.
const BOUND: usize = 64 << 20;

/// Arbitrary inputs; mutations of the seed recordings.
const CASES: u32 = 20_000;
const MUTATIONS: u32 = 50_000;

fn runner(seed: u8, cases: u32) -> TestRunner {
    TestRunner::new_with_rng(
        Config {
            cases,
            failure_persistence: None,
            ..Config::default()
        },
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
    )
}

/// What reading one input came to.
#[derive(Debug, Default)]
struct Outcomes {
    complete: u64,
    cut_off: u64,
    malformed: u64,
    not_mcap: u64,
    messages: u64,
    decoded: u64,
    undecodable: u64,
}

/// Reads `bytes` and decodes every message (tactile samples and frames) as `deftgrip replay`
/// does; a panic or an allocation above [`BOUND`] fails the case with the input in hex.
fn read_one(bytes: &[u8], out: &mut Outcomes) -> Result<(), TestCaseError> {
    let got = catch_unwind(AssertUnwindSafe(|| {
        let (mut messages, mut decoded, mut undecodable) = (0, 0, 0);
        let r = read::read_bytes(
            Path::new("fuzz.mcap"),
            bytes,
            |m: &RecordedMessage<'_>| -> Result<(), ReadError> {
                messages += 1;
                let ok = if m.schema_name == "deftgrip.TactileSample.v1" {
                    read::decode::<TactileSample>(m).is_ok()
                } else {
                    read::decode_frame(m).is_ok()
                };
                if ok {
                    decoded += 1;
                } else {
                    undecodable += 1;
                }
                Ok(())
            },
        );
        (r, messages, decoded, undecodable)
    }));
    let hex = || bytes.iter().map(|b| format!("{b:02x}")).collect::<String>();
    let Ok((r, messages, decoded, undecodable)) = got else {
        return Err(TestCaseError::fail(format!("panicked on {}", hex())));
    };
    if ALLOC.get() > BOUND {
        return Err(TestCaseError::fail(format!(
            "an allocation of {} bytes on a {}-byte input: {}",
            ALLOC.get(),
            bytes.len(),
            hex()
        )));
    }
    out.messages += messages;
    out.decoded += decoded;
    out.undecodable += undecodable;
    match r {
        Ok(Ok(info)) if info.complete => out.complete += 1,
        Ok(Ok(_)) => out.cut_off += 1,
        Ok(Err(e)) => return Err(TestCaseError::fail(format!("the handler failed: {e}"))),
        Err(ReadError::Malformed { .. }) => out.malformed += 1,
        Err(ReadError::NotMcap { .. }) => out.not_mcap += 1,
        Err(e) => return Err(TestCaseError::fail(format!("unexpected error {e}"))),
    }
    Ok(())
}

#[test]
fn arbitrary_bytes_never_panic_nor_allocate_from_a_declared_length() {
    let out = RefCell::new(Outcomes::default());
    let start = Instant::now();
    // Half the inputs start with the magic and a header, so that most reach the records;
    // half end as a closed file does (a footer and the magic), so that a length running past
    // their end is a lie to refuse, not where the file was cut.
    let inputs = (any::<bool>(), vec(any::<u8>(), 0..4096), any::<bool>());
    runner(16, CASES)
        .run(&inputs, |(magic, tail, closed)| {
            let mut bytes = if magic {
                support::file_start()
            } else {
                Vec::new()
            };
            bytes.extend(tail);
            if closed {
                bytes.extend(support::file_end());
            }
            read_one(&bytes, &mut out.borrow_mut())
        })
        .unwrap();
    let out = out.into_inner();
    println!(
        "{CASES} arbitrary inputs in {:.2} s: {out:?}; largest allocation {} bytes",
        start.elapsed().as_secs_f64(),
        ALLOC.get()
    );
    assert_eq!(
        out.complete + out.cut_off + out.malformed + out.not_mcap,
        u64::from(CASES)
    );
    assert!(
        out.not_mcap > 0 && out.malformed > 0 && out.cut_off > 0,
        "{out:?}"
    );
}

/// Mutations of a seed file: overwrite a byte, flip a bit, write a 64-bit length (one of the
/// lengths that broke the reader before, or any), cut the file, duplicate or delete a range.
fn mutate(seed: &[u8], mutations: &[(u32, u8, u64)]) -> Vec<u8> {
    const LENGTHS: [u64; 8] = [0, 1, 8, 1 << 20, 1 << 32, 1 << 40, 1 << 63, u64::MAX];
    let mut f = seed.to_vec();
    for &(at, kind, value) in mutations {
        if f.is_empty() {
            break;
        }
        let i = at as usize % f.len();
        match kind % 6 {
            0 => f[i] = value as u8,
            1 => f[i] ^= 1 << (value % 8),
            2 => {
                let len = if value & 1 == 0 {
                    LENGTHS[(value >> 1) as usize % LENGTHS.len()]
                } else {
                    value >> 1
                };
                for (k, b) in len.to_le_bytes().iter().enumerate() {
                    if let Some(x) = f.get_mut(i + k) {
                        *x = *b;
                    }
                }
            }
            3 => f.truncate(i),
            4 => {
                let end = (i + 1 + (value as usize % 64)).min(f.len());
                let copy = f[i..end].to_vec();
                f.splice(i..i, copy);
            }
            _ => {
                let end = (i + 1 + (value as usize % 64)).min(f.len());
                f.drain(i..end);
            }
        }
    }
    f
}

#[test]
fn mutated_recordings_never_panic_nor_allocate_from_a_declared_length() {
    let dir = tempfile::tempdir().unwrap();
    let seeds: Vec<Vec<u8>> = [(true, 1024), (false, 1024), (true, 64 * 1024)]
        .into_iter()
        .enumerate()
        .map(|(k, (zstd, chunk))| {
            let sub = dir.path().join(k.to_string());
            std::fs::read(support::small_recording(&sub, zstd, chunk)).unwrap()
        })
        .collect();
    // The seeds themselves read completely: 12 samples and 3 frames of each kind.
    for seed in &seeds {
        let mut out = Outcomes::default();
        read_one(seed, &mut out).unwrap();
        assert_eq!(
            (out.complete, out.decoded, out.undecodable),
            (1, 18, 0),
            "{out:?}"
        );
    }
    // From here on the largest allocation is the reader's (the writer's 256 KiB buffer made
    // the seeds).
    ALLOC.reset();
    let out = RefCell::new(Outcomes::default());
    let start = Instant::now();
    let inputs = (
        0..seeds.len(),
        vec((any::<u32>(), any::<u8>(), any::<u64>()), 1..6),
    );
    runner(61, MUTATIONS)
        .run(&inputs, |(seed, mutations)| {
            read_one(&mutate(&seeds[seed], &mutations), &mut out.borrow_mut())
        })
        .unwrap();
    let out = out.into_inner();
    println!(
        "{MUTATIONS} mutated recordings ({}, {} and {} bytes) in {:.2} s: {out:?}; largest allocation {} bytes",
        seeds[0].len(),
        seeds[1].len(),
        seeds[2].len(),
        start.elapsed().as_secs_f64(),
        ALLOC.get()
    );
    assert_eq!(
        out.complete + out.cut_off + out.malformed + out.not_mcap,
        u64::from(MUTATIONS)
    );
    // The mutations reach every outcome: files still whole, cut short, refused; messages
    // decoded and messages refused by their decoder.
    assert!(
        out.complete > 0 && out.cut_off > 0 && out.malformed > 0,
        "{out:?}"
    );
    assert!(out.decoded > 0 && out.undecodable > 0, "{out:?}");
}
