//! The run's event log file (`events.jsonl`), written so that the disk cannot stop the
//! supervisor: a line that cannot be written is dropped and counted, the file is opened and
//! tried again at most once a second, and the supervisor is told when the log stops and
//! when it works again (so that both end up in its events and its summary). A write that
//! fails half-way is cut back to the last whole line, so the file stays one JSON object per
//! line.

use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

/// Time between two attempts to write to a log that failed, nanoseconds.
pub const RETRY_NS: u64 = 1_000_000_000;

/// What changed with the last line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    /// The log stopped working: the error, with the file's path.
    Failed(String),
    /// The log works again after an outage in which `dropped` lines were lost.
    Resumed {
        /// Lines lost during the outage.
        dropped: u64,
    },
}

/// The event log of one run.
#[derive(Debug)]
pub struct EventLog {
    path: PathBuf,
    file: Option<File>,
    /// Lines written.
    pub written: u64,
    /// Lines dropped because they could not be written.
    pub dropped: u64,
    /// Failed attempts to open or write the file.
    pub errors: u64,
    /// The latest error, with the file's path.
    pub last_error: Option<String>,
    /// Lines dropped in the current outage, when the log is failing.
    outage: Option<u64>,
    retry_at_ns: u64,
}

impl EventLog {
    /// The log at `path`, opened for appending (created owner-only when missing; a symbolic
    /// link is followed, not replaced). An open that fails is the log's first error, not the
    /// supervisor's: it is reported by the first [`EventLog::write`].
    pub fn open(path: &Path) -> EventLog {
        let mut log = EventLog {
            path: path.to_path_buf(),
            file: None,
            written: 0,
            dropped: 0,
            errors: 0,
            last_error: None,
            outage: None,
            retry_at_ns: 0,
        };
        match log.open_file() {
            Ok(f) => log.file = Some(f),
            Err(e) => log.last_error = Some(e),
        }
        log
    }

    fn open_file(&self) -> Result<File, String> {
        OpenOptions::new()
            .create(true)
            .append(true)
            .mode(0o600)
            .open(&self.path)
            .map_err(|e| {
                format!(
                    "{}: cannot be opened for appending: {e}",
                    self.path.display()
                )
            })
    }

    /// `true` while lines are being dropped.
    pub fn failing(&self) -> bool {
        self.outage.is_some() || self.file.is_none()
    }

    /// Writes `line` and a newline at `now_ns`; a line that cannot be written is dropped and
    /// counted. Returns the change of the log's state, if any.
    pub fn write(&mut self, line: &str, now_ns: u64) -> Option<Change> {
        if self.failing() {
            if now_ns < self.retry_at_ns {
                self.drop_line();
                return None;
            }
            // Open again: the file may have been removed or replaced (rotated) meanwhile.
            match self.open_file() {
                Ok(f) => self.file = Some(f),
                Err(e) => return self.fail(e, now_ns),
            }
        }
        let Some(file) = self.file.as_mut() else {
            return self.fail(format!("{}: not open", self.path.display()), now_ns);
        };
        let mut buf = Vec::with_capacity(line.len() + 1);
        buf.extend_from_slice(line.as_bytes());
        buf.push(b'\n');
        // A regular file's length, to cut a half-written line back off.
        let before = file
            .metadata()
            .ok()
            .filter(|m| m.is_file())
            .map(|m| m.len());
        match file.write_all(&buf) {
            Ok(()) => {
                self.written += 1;
                self.outage
                    .take()
                    .map(|dropped| Change::Resumed { dropped })
            }
            Err(e) => {
                if let Some(len) = before {
                    let _ = file.set_len(len);
                }
                self.fail(
                    format!("{}: write failed: {e}", self.path.display()),
                    now_ns,
                )
            }
        }
    }

    fn drop_line(&mut self) {
        self.dropped += 1;
        if let Some(d) = self.outage.as_mut() {
            *d += 1;
        } else {
            self.outage = Some(1);
        }
    }

    fn fail(&mut self, error: String, now_ns: u64) -> Option<Change> {
        self.errors += 1;
        self.retry_at_ns = now_ns.saturating_add(RETRY_NS);
        let first = self.outage.is_none();
        self.drop_line();
        self.last_error = Some(error.clone());
        first.then_some(Change::Failed(error))
    }

    /// The log's counts in words, for the event and the summary.
    pub fn describe(&self) -> String {
        format!(
            "{} lines written, {} dropped, {} failed writes{}",
            self.written,
            self.dropped,
            self.errors,
            self.last_error
                .as_deref()
                .map(|e| format!("; last error: {e}"))
                .unwrap_or_default()
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_on_a_full_disk_drops_and_counts_lines_and_retries_once_a_second() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        std::os::unix::fs::symlink("/dev/full", &path).unwrap();
        let mut log = EventLog::open(&path);
        let failed = log.write("{\"id\":1}", 0);
        assert!(
            matches!(&failed, Some(Change::Failed(e)) if e.contains("No space left on device")),
            "{failed:?}"
        );
        // Within the second: dropped without a write.
        assert_eq!(log.write("{\"id\":2}", RETRY_NS / 2), None);
        assert_eq!((log.dropped, log.errors), (2, 1));
        // After it: tried again, fails again, still the same outage.
        assert_eq!(log.write("{\"id\":3}", RETRY_NS), None);
        assert_eq!((log.dropped, log.errors, log.written), (3, 2, 0));
        // The link is still a link to /dev/full: nothing replaced it.
        assert_eq!(std::fs::read_link(&path).unwrap(), Path::new("/dev/full"));
        assert!(
            log.describe().contains("3 dropped, 2 failed writes"),
            "{}",
            log.describe()
        );
    }

    #[test]
    fn a_log_that_works_again_says_how_many_lines_it_lost_and_keeps_whole_lines() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("events.jsonl");
        std::os::unix::fs::symlink("/dev/full", &path).unwrap();
        let mut log = EventLog::open(&path);
        assert!(matches!(log.write("a", 0), Some(Change::Failed(_))));
        assert_eq!(log.write("b", 10), None);
        // The disk is free again (the link replaced by a real file, as by a rotation).
        std::fs::remove_file(&path).unwrap();
        assert_eq!(
            log.write("c", RETRY_NS + 10),
            Some(Change::Resumed { dropped: 2 })
        );
        assert_eq!(log.write("d", RETRY_NS + 20), None);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "c\nd\n");
        assert_eq!((log.written, log.dropped, log.errors), (2, 2, 1));
    }

    #[test]
    fn a_folder_that_cannot_hold_the_log_is_an_error_of_the_log_not_of_the_caller() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("missing/events.jsonl");
        let mut log = EventLog::open(&path);
        assert!(log.failing());
        let failed = log.write("x", 0);
        assert!(
            matches!(&failed, Some(Change::Failed(e)) if e.contains("cannot be opened")),
            "{failed:?}"
        );
        assert_eq!(log.dropped, 1);
    }
}
