//! The `replay` backend: a recorded CSV (see `processes/tactile/README.md`) played back at its
//! recorded times. The whole file is read and checked when the process starts, so playback
//! never touches the disk and a malformed file is refused before anything is published, with
//! an error naming the line and the column.

use std::path::{Path, PathBuf};

use crate::{MAX_TACTELS, Reading};

/// Why a recording was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}:{line}:{column}: {message}", path.display())]
pub struct ReplayError {
    /// The file.
    pub path: PathBuf,
    /// 1-based line, 0 when the file could not be read.
    pub line: usize,
    /// 1-based column (field number), 0 when the whole line is wrong.
    pub column: usize,
    /// What is wrong and what is accepted.
    pub message: String,
}

/// One recorded reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Time since the start of the recording, microseconds.
    pub t_us: u64,
    /// Forces, newtons; entries past `n` are zero.
    pub force_n: [f32; MAX_TACTELS],
}

/// A checked recording.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    /// Force columns.
    pub n_tactels: usize,
    /// Rows in time order.
    pub rows: Vec<Row>,
}

impl Recording {
    /// Reads and checks `path`: a CSV, or an MCAP recording of the recorder (by the extension
    /// `.mcap`, see [`Recording::load_mcap`]).
    pub fn load(path: &Path) -> Result<Self, ReplayError> {
        if path.extension().is_some_and(|x| x == "mcap") {
            return Self::load_mcap(path);
        }
        let text = std::fs::read_to_string(path).map_err(|e| ReplayError {
            path: path.to_path_buf(),
            line: 0,
            column: 0,
            message: format!("cannot read the recording: {e}"),
        })?;
        Self::parse(path, &text)
    }

    /// Reads the `tactile/sample` messages of an MCAP recording (`deftgrip-recorder`), bit
    /// for bit, in recorded order; row times are the samples' capture times (`origin_ns`)
    /// relative to the first. A file cut off by SIGKILL is read up to its last complete chunk.
    /// Every sample must have the first one's tactel count, 2 to 32, and finite forces.
    pub fn load_mcap(path: &Path) -> Result<Self, ReplayError> {
        let err = |message: String| ReplayError {
            path: path.to_path_buf(),
            line: 0,
            column: 0,
            message,
        };
        let mut samples: Vec<shm_types::TactileSample> = Vec::new();
        let info = recording::read::read_file(path, |m| {
            if m.topic == shm_types::service::TACTILE_SAMPLE.name {
                samples.push(recording::read::decode(m)?);
            }
            Ok(())
        })
        .map_err(|e| err(e.to_string()))?
        .map_err(|e: recording::read::ReadError| err(e.to_string()))?;
        let Some(first) = samples.first() else {
            return Err(err(format!(
                "no tactile/sample messages in the recording; its topics: {}",
                info.per_topic
                    .keys()
                    .map(String::as_str)
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        };
        let n = first.n_tactels as usize;
        if !(2..=MAX_TACTELS).contains(&n) {
            return Err(err(format!(
                "the first sample has {n} tactels; accepted: 2 to {MAX_TACTELS}"
            )));
        }
        let t0 = first.stamp.origin_ns;
        let mut rows = Vec::with_capacity(samples.len());
        let mut last_t = 0u64;
        for (i, s) in samples.iter().enumerate() {
            if s.n_tactels as usize != n {
                return Err(err(format!(
                    "tactile/sample message {} (seq {}) has {} tactels; the first has {n}",
                    i + 1,
                    s.stamp.seq,
                    s.n_tactels
                )));
            }
            if !s.forces().iter().all(|f| f.is_finite()) {
                return Err(err(format!(
                    "tactile/sample message {} (seq {}) has a force that is not finite",
                    i + 1,
                    s.stamp.seq
                )));
            }
            // A restarted sampler's clock is the same CLOCK_MONOTONIC: times never go back,
            // except for samples recorded out of order, which play at the previous time.
            let t_us = (s.stamp.origin_ns.saturating_sub(t0) / 1000).max(last_t);
            last_t = t_us;
            rows.push(Row {
                t_us,
                force_n: s.force_n,
            });
        }
        Ok(Recording { n_tactels: n, rows })
    }

    /// Checks `text` as if read from `path`. The header is `t_us,f1,…,fn` (2 ≤ n ≤ 32); every
    /// row has as many fields, `t_us` an unsigned integer that never decreases, forces finite
    /// numbers. Blank lines and lines starting with `#` are skipped.
    pub fn parse(path: &Path, text: &str) -> Result<Self, ReplayError> {
        let err = |line: usize, column: usize, message: String| ReplayError {
            path: path.to_path_buf(),
            line,
            column,
            message,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim_end_matches('\r')));
        let (header_line, header) = lines
            .by_ref()
            .find(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'))
            .ok_or_else(|| {
                err(
                    1,
                    0,
                    "empty recording: expected a header `t_us,f1,…,fn`".into(),
                )
            })?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        if names[0] != "t_us" {
            return Err(err(
                header_line,
                1,
                format!("header column 1 is \"{}\"; expected \"t_us\"", names[0]),
            ));
        }
        for (i, name) in names.iter().enumerate().skip(1) {
            if *name != format!("f{i}") {
                return Err(err(
                    header_line,
                    i + 1,
                    format!("header column {} is \"{name}\"; expected \"f{i}\"", i + 1),
                ));
            }
        }
        let n = names.len() - 1;
        if !(2..=MAX_TACTELS).contains(&n) {
            return Err(err(
                header_line,
                0,
                format!("{n} force columns; accepted: 2 to {MAX_TACTELS} (f1 … fn)"),
            ));
        }
        let mut rows = Vec::new();
        let mut last_t = 0u64;
        for (line, text) in lines {
            if text.trim().is_empty() || text.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = text.split(',').map(str::trim).collect();
            if fields.len() != n + 1 {
                // The column of the first missing field, or of the first one too many.
                let column = if fields.len() < n + 1 {
                    fields.len() + 1
                } else {
                    n + 2
                };
                return Err(err(
                    line,
                    column,
                    format!(
                        "{} fields; the header has {} (t_us and {n} forces)",
                        fields.len(),
                        n + 1
                    ),
                ));
            }
            let t_us: u64 = fields[0].parse().map_err(|_| {
                err(
                    line,
                    1,
                    format!(
                        "t_us \"{}\" is not an unsigned integer of microseconds",
                        fields[0]
                    ),
                )
            })?;
            if t_us < last_t {
                return Err(err(
                    line,
                    1,
                    format!(
                        "t_us {t_us} is before the previous row's {last_t}; rows must be in time order"
                    ),
                ));
            }
            last_t = t_us;
            let mut force_n = [0.0f32; MAX_TACTELS];
            for (i, field) in fields[1..].iter().enumerate() {
                let v: f32 = field
                    .parse()
                    .ok()
                    .filter(|v: &f32| v.is_finite())
                    .ok_or_else(|| {
                        err(
                            line,
                            i + 2,
                            format!("f{} \"{field}\" is not a finite number of newtons", i + 1),
                        )
                    })?;
                force_n[i] = v;
            }
            rows.push(Row { t_us, force_n });
        }
        if rows.is_empty() {
            return Err(err(
                header_line,
                0,
                "the recording has a header but no rows".into(),
            ));
        }
        Ok(Recording { n_tactels: n, rows })
    }
}

/// Plays a recording against a clock: row k is due at `start_ns + t_us(k)`.
#[derive(Debug, Clone)]
pub struct Player {
    recording: Recording,
    start_ns: u64,
    next: usize,
    repeat: bool,
    /// Rows passed over because a newer one was already due (the sampler runs slower than the
    /// recording).
    pub skipped: u64,
}

impl Player {
    /// Starts playback at `start_ns`; with `repeat`, the recording starts over after its last
    /// row (one recording period later).
    pub fn new(recording: Recording, start_ns: u64, repeat: bool) -> Self {
        Player {
            recording,
            start_ns,
            next: 0,
            repeat,
            skipped: 0,
        }
    }

    /// Whether every row has been played (never with `repeat`).
    pub fn finished(&self) -> bool {
        !self.repeat && self.next >= self.recording.rows.len()
    }

    /// The newest row due at `now_ns` that was not played yet, stamped at its recorded time.
    pub fn poll(&mut self, now_ns: u64) -> Option<Reading> {
        let rows = &self.recording.rows;
        if self.repeat && self.next >= rows.len() {
            // One round lasts the recording plus one mean row interval, so the first row of
            // the next round follows the last one as the rows follow each other.
            let last_us = rows[rows.len() - 1].t_us;
            let interval_us = if rows.len() > 1 {
                last_us / (rows.len() as u64 - 1)
            } else {
                10_000
            };
            self.start_ns += (last_us + interval_us.max(1)) * 1000;
            self.next = 0;
        }
        let mut due = None;
        while self.next < rows.len() && self.start_ns + rows[self.next].t_us * 1000 <= now_ns {
            if due.is_some() {
                self.skipped += 1;
            }
            due = Some(self.next);
            self.next += 1;
        }
        due.map(|k| Reading {
            board_seq: k as u32,
            t_us: rows[k].t_us,
            n_tactels: self.recording.n_tactels as u32,
            force_n: rows[k].force_n,
            captured_ns: self.start_ns + rows[k].t_us * 1000,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = "# recorded on hand 1\nt_us,f1,f2\n0,1.0,2.0\n10000,1.1,2.1\n20000,1.2,2.2\n30000,1.3,2.3\n";

    fn parse(text: &str) -> Result<Recording, ReplayError> {
        Recording::parse(Path::new("grasp.csv"), text)
    }

    #[test]
    fn an_mcap_recording_plays_its_tactile_samples_bit_for_bit_at_their_capture_times() {
        use bytemuck::Zeroable;
        use recording::writer::{ChannelDef, Recording as McapRecording, WriterOptions};
        use shm_types::TactileSample;

        let dir = tempfile::tempdir().unwrap();
        let channels = vec![ChannelDef {
            topic: "tactile/sample".into(),
            schema_name: "deftgrip.TactileSample.v1".into(),
            schema: recording::encode::schema::<TactileSample>(),
        }];
        let options = WriterOptions {
            dir: dir.path().to_path_buf(),
            name: "grasp".into(),
            chunk_bytes: 4096,
            zstd: true,
            max_bytes: 0,
            max_duration_ns: 0,
        };
        let mut rec = McapRecording::new(options, channels, Default::default(), Vec::new());
        let path = rec.open(0).unwrap().to_path_buf();
        let mut buf = Vec::new();
        for k in 0..5u64 {
            let mut s = TactileSample::zeroed();
            s.stamp.seq = k + 1;
            s.stamp.origin_ns = 7_000_000_000 + k * 10_000_000;
            s.n_tactels = 2;
            s.force_n[0] = f32::from_bits(0x3f80_0001 + k as u32);
            s.force_n[1] = 0.3;
            recording::encode::encode(&s, &mut buf);
            rec.write(0, k + 1, s.stamp.origin_ns, s.stamp.origin_ns, &buf)
                .unwrap();
        }
        rec.close(&Default::default()).unwrap();
        let r = Recording::load(&path).unwrap();
        assert_eq!(r.n_tactels, 2);
        assert_eq!(r.rows.len(), 5);
        assert_eq!(r.rows[3].t_us, 30_000);
        assert_eq!(r.rows[3].force_n[0].to_bits(), 0x3f80_0004);

        // A recording without tactile samples says which topics it has.
        let empty = dir.path().join("empty.mcap");
        let mut rec = McapRecording::new(
            WriterOptions {
                dir: dir.path().to_path_buf(),
                name: "empty".into(),
                chunk_bytes: 4096,
                zstd: false,
                max_bytes: 0,
                max_duration_ns: 0,
            },
            Vec::new(),
            Default::default(),
            Vec::new(),
        );
        let made = rec.open(0).unwrap().to_path_buf();
        rec.close(&Default::default()).unwrap();
        std::fs::rename(made, &empty).unwrap();
        let e = Recording::load(&empty).unwrap_err();
        assert!(e.message.contains("no tactile/sample messages"), "{e}");
    }

    #[test]
    fn a_good_recording_is_read_whole() {
        let r = parse(GOOD).unwrap();
        assert_eq!(r.n_tactels, 2);
        assert_eq!(r.rows.len(), 4);
        assert_eq!((r.rows[3].t_us, r.rows[3].force_n[1]), (30_000, 2.3));
    }

    #[test]
    fn a_malformed_recording_names_the_line_and_column() {
        let e = parse("t_us,f1,f2\n0,1.0,2.0\n10000,1.1,x\n").unwrap_err();
        assert_eq!((e.line, e.column), (3, 3));
        assert_eq!(
            e.to_string(),
            "grasp.csv:3:3: f2 \"x\" is not a finite number of newtons"
        );

        let e = parse("t_us,f1,f2\n0,1.0,2.0\n10000,1.1\n").unwrap_err();
        assert_eq!((e.line, e.column), (3, 3), "{e}");
        let e = parse("t_us,f1,f2\n0,1.0,2.0,3.0\n").unwrap_err();
        assert_eq!((e.line, e.column), (2, 4), "{e}");

        let e = parse("t_us,f1,f2\n10,1.0,2.0\n5,1.1,2.1\n").unwrap_err();
        assert_eq!((e.line, e.column), (3, 1));
        assert!(e.message.contains("time order"), "{e}");

        let e = parse("time,f1,f2\n0,1,1\n").unwrap_err();
        assert_eq!((e.line, e.column), (1, 1));
        let e = parse("t_us,f1,f3\n0,1,1\n").unwrap_err();
        assert_eq!((e.line, e.column), (1, 3));
        assert!(e.message.contains("expected \"f2\""), "{e}");
        let e = parse("t_us,f1\n0,1\n").unwrap_err();
        assert!(e.message.contains("2 to 32"), "{e}");
        let e = parse("t_us,f1,f2\n").unwrap_err();
        assert!(e.message.contains("no rows"), "{e}");
        let e = parse("t_us,f1,f2\n-1,1,1\n").unwrap_err();
        assert_eq!((e.line, e.column), (2, 1));
    }

    #[test]
    fn playback_follows_the_recorded_times() {
        let start = 1_000_000_000;
        let mut p = Player::new(parse(GOOD).unwrap(), start, false);
        assert_eq!(p.poll(start - 1), None, "nothing before the start");
        let r = p.poll(start).unwrap();
        assert_eq!((r.board_seq, r.captured_ns), (0, start));
        assert_eq!(
            p.poll(start + 5_000_000),
            None,
            "the next row is due at 10 ms"
        );
        // At 25 ms rows 1 (10 ms) and 2 (20 ms) are due: the newest is played, one skipped.
        let r = p.poll(start + 25_000_000).unwrap();
        assert_eq!(
            (r.board_seq, r.t_us, r.captured_ns, p.skipped),
            (2, 20_000, start + 20_000_000, 1)
        );
        assert_eq!(p.poll(start + 30_000_000).unwrap().board_seq, 3);
        assert!(p.finished());
        assert_eq!(p.poll(start + 100_000_000), None);
    }

    #[test]
    fn repeat_starts_over_after_the_last_row() {
        let start = 0;
        let mut p = Player::new(parse(GOOD).unwrap(), start, true);
        for t_ms in [0, 10, 20, 30] {
            p.poll(t_ms * 1_000_000).unwrap();
        }
        assert!(!p.finished());
        // The rows are 10 ms apart, so the second round starts at 40 ms.
        assert_eq!(p.poll(39_000_000), None);
        let r = p.poll(40_000_000).unwrap();
        assert_eq!((r.board_seq, r.captured_ns), (0, 40_000_000));
    }

    #[test]
    fn a_missing_file_is_reported_with_its_path() {
        let e = Recording::load(Path::new("/nonexistent/grasp.csv")).unwrap_err();
        assert!(
            e.to_string()
                .starts_with("/nonexistent/grasp.csv:0:0: cannot read"),
            "{e}"
        );
    }
}
