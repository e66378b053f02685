//! The tactile process: a periodic sampler, 100 Hz by default (50–1000 Hz accepted), that
//! publishes one `tactile/sample` ([`shm_types::TactileSample`]) per release with a new reading,
//! stamped with the reading's capture time, and measures its own release lateness (reported in
//! its health messages). It feeds paper 001's slip regulator (§V: FSRs sampled at 100 Hz).
//!
//! Backends, chosen by `backend` in the graph file:
//! - `sim`: the latest `world/tactile` sample of the simulated cell, captured at the release;
//! - `serial`: a sensor board's line protocol ([`serial`]), read on a thread of its own;
//! - `replay`: a recorded CSV or MCAP recording ([`replay`]), paced at its recorded times.
//!
//! `processes/tactile/README.md` documents the serial protocol and the CSV format.

#![forbid(unsafe_code)]

pub mod process;
pub mod replay;
pub mod serial;

use std::time::Duration;

use bytemuck::Zeroable;
use serde::Deserialize;
use shm_types::{Stamp, TactileSample};

/// Largest number of tactels, as in [`shm_types::MAX_TACTELS`].
pub const MAX_TACTELS: usize = shm_types::MAX_TACTELS;
/// Slowest sampling rate accepted, hertz.
pub const MIN_RATE_HZ: f64 = 50.0;
/// Fastest sampling rate accepted, hertz.
pub const MAX_RATE_HZ: f64 = 1000.0;

/// One reading of every tactel, from any backend.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// The board's own line number (serial) or the row index (replay), else 0.
    pub board_seq: u32,
    /// The board's or the recording's time, microseconds (informative).
    pub t_us: u64,
    /// Valid entries of `force_n`.
    pub n_tactels: u32,
    /// Forces, newtons.
    pub force_n: [f32; MAX_TACTELS],
    /// CLOCK_MONOTONIC time of capture, nanoseconds.
    pub captured_ns: u64,
}

impl Reading {
    /// The message to publish: stamped at capture; the port fills seq, publish time, source.
    pub fn to_sample(&self) -> TactileSample {
        let mut s = TactileSample::zeroed();
        s.stamp = Stamp::captured_at(self.captured_ns);
        s.n_tactels = self.n_tactels.min(MAX_TACTELS as u32);
        s.board_seq = self.board_seq;
        let n = s.n_tactels as usize;
        s.force_n[..n].copy_from_slice(&self.force_n[..n]);
        s
    }
}

/// `[process.params]` of a `tactile` process.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TactileParams {
    /// Tactels per reading (serial: forces per line; sim: must match the world), 2–32.
    pub n_tactels: usize,
    /// Serial: the device path.
    pub device: String,
    /// Serial: the baud rate.
    pub baud: u32,
    /// Serial: first wait before reopening a vanished device, milliseconds (doubles).
    pub retry_min_ms: u64,
    /// Serial: longest wait between reopen attempts, milliseconds.
    pub retry_max_ms: u64,
    /// Replay: the CSV file, or an MCAP recording (`.mcap`: its `tactile/sample` messages).
    pub file: String,
    /// Replay: start over after the last row instead of stopping.
    pub repeat: bool,
    /// Serial: the smallest force the board can report, newtons; a reading below it is
    /// implausible, counted and not published.
    pub force_min_n: f32,
    /// Serial: the largest force the board can report, newtons; a reading above it is
    /// implausible, counted and not published.
    pub force_max_n: f32,
    /// Serial: a board that is connected but sends no valid line for longer than this (only
    /// garbage, only implausible forces, or nothing) is lost, as an unplugged one is,
    /// milliseconds.
    pub silent_ms: u64,
}

/// Default of `force_min_n`: the FSRs of paper 001 (§V) read 0.1–10 N; a board that subtracts
/// its unloaded reading reports noise around zero, so a small negative reading is the
/// sensor's, and −1 N is not.
pub const DEFAULT_FORCE_MIN_N: f32 = -1.0;
/// Default of `force_max_n`: twice the FSRs' rated 10 N (paper 001 §V). Above its rating an
/// FSR saturates and a board's calibration extrapolates, so a reading somewhat above 10 N can
/// still be the sensor's; 20 N is twice what it can tell apart and five times the T42 cell's
/// 4 N crush guard, and 1e30 N is never one.
pub const DEFAULT_FORCE_MAX_N: f32 = 20.0;
/// Default of `silent_ms`: ten lines of a board streaming at paper 001's 100 Hz.
pub const DEFAULT_SILENT_MS: u64 = 100;

impl Default for TactileParams {
    fn default() -> Self {
        TactileParams {
            n_tactels: 2,
            device: "/dev/ttyACM0".into(),
            baud: 115_200,
            retry_min_ms: 100,
            retry_max_ms: 5000,
            file: String::new(),
            repeat: false,
            force_min_n: DEFAULT_FORCE_MIN_N,
            force_max_n: DEFAULT_FORCE_MAX_N,
            silent_ms: DEFAULT_SILENT_MS,
        }
    }
}

/// A setting the tactile process refuses.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{key}` = {value}: {accepted}")]
pub struct SettingError {
    /// The key (`period`, or a `params` key).
    pub key: &'static str,
    /// The value given.
    pub value: String,
    /// What is accepted.
    pub accepted: String,
}

/// Checks a sampling period: 50–1000 Hz, i.e. 1–20 ms.
pub fn check_period(period: Duration) -> Result<Duration, SettingError> {
    let rate_hz = 1.0 / period.as_secs_f64();
    if (MIN_RATE_HZ - 1e-9..=MAX_RATE_HZ + 1e-9).contains(&rate_hz) {
        Ok(period)
    } else {
        Err(SettingError {
            key: "period",
            value: format!("{period:?} ({rate_hz:.1} Hz)"),
            accepted: format!(
                "accepted: a sampling rate of {MIN_RATE_HZ} to {MAX_RATE_HZ} Hz, i.e. a period of 1 ms to 20 ms (paper 001 samples at 100 Hz: \"10 ms\")"
            ),
        })
    }
}

/// Why a release that is not periodic is refused.
pub const NOT_PERIODIC: &str =
    "a tactile process is periodic: give it `period = \"10 ms\"` (50–1000 Hz)";

/// Checks `silent_ms` against the sampling period: at least two periods.
pub fn check_silent(silent_ms: u64, period: Duration) -> Result<(), SettingError> {
    if Duration::from_millis(silent_ms) >= 2 * period {
        Ok(())
    } else {
        Err(SettingError {
            key: "silent_ms",
            value: format!("{silent_ms} (period {period:?})"),
            accepted: format!(
                "accepted: at least two sampling periods, {} ms or more",
                (2 * period).as_millis().max(1)
            ),
        })
    }
}

impl runtime::Validate for TactileParams {
    /// The params for the entry's backend, and the entry's release: periodic at 50–1000 Hz
    /// (what [`process::Tactile::new`] refuses is refused here too, so `deftgrip check` finds
    /// it), and for the serial backend a `silent_ms` of at least two periods (a shorter one
    /// would call a healthy board lost between two of its lines).
    fn validate_params(&self, entry: &runtime::ProcessSpec) -> Result<(), runtime::Invalid> {
        let runtime::Release::Periodic(period) = entry.release else {
            return Err(runtime::Invalid::new("", NOT_PERIODIC));
        };
        check_period(period).map_err(|e| runtime::Invalid::new("", e.to_string()))?;
        let as_invalid = |e: SettingError| {
            if e.key == "backend" {
                runtime::Invalid::new("", e.to_string())
            } else {
                runtime::Invalid::new(e.key, format!("{} given; {}", e.value, e.accepted))
            }
        };
        self.validate(&entry.backend).map_err(as_invalid)?;
        if entry.backend == "serial" {
            check_silent(self.silent_ms, period).map_err(as_invalid)?;
        }
        Ok(())
    }
}

impl TactileParams {
    /// Checks the settings a backend uses.
    pub fn validate(&self, backend: &str) -> Result<(), SettingError> {
        if !(2..=MAX_TACTELS).contains(&self.n_tactels) {
            return Err(SettingError {
                key: "n_tactels",
                value: self.n_tactels.to_string(),
                accepted: "accepted: 2 to 32".into(),
            });
        }
        match backend {
            "sim" => Ok(()),
            "serial" => {
                if !(self.force_min_n.is_finite()
                    && self.force_max_n.is_finite()
                    && self.force_min_n < self.force_max_n)
                {
                    return Err(SettingError {
                        key: "force_min_n",
                        value: format!("{} (force_max_n {})", self.force_min_n, self.force_max_n),
                        accepted: format!(
                            "accepted: finite forces with force_min_n < force_max_n, the range the board can report (default {DEFAULT_FORCE_MIN_N} to {DEFAULT_FORCE_MAX_N} N for paper 001's 0.1–10 N FSRs)"
                        ),
                    });
                }
                if self.device.is_empty() {
                    return Err(SettingError {
                        key: "device",
                        value: "\"\"".into(),
                        accepted: "accepted: a device path such as \"/dev/ttyACM0\"".into(),
                    });
                }
                if self.baud == 0 {
                    return Err(SettingError {
                        key: "baud",
                        value: "0".into(),
                        accepted: "accepted: a baud rate such as 115200".into(),
                    });
                }
                if self.retry_min_ms == 0 || self.retry_max_ms < self.retry_min_ms {
                    return Err(SettingError {
                        key: "retry_min_ms",
                        value: format!(
                            "{} (retry_max_ms {})",
                            self.retry_min_ms, self.retry_max_ms
                        ),
                        accepted: "accepted: 1 ≤ retry_min_ms ≤ retry_max_ms".into(),
                    });
                }
                Ok(())
            }
            "replay" => {
                if self.file.is_empty() {
                    return Err(SettingError {
                        key: "file",
                        value: "\"\"".into(),
                        accepted: "accepted: the path of a recorded CSV".into(),
                    });
                }
                Ok(())
            }
            other => Err(SettingError {
                key: "backend",
                value: format!("\"{other}\""),
                accepted: "accepted: \"sim\", \"serial\" or \"replay\"".into(),
            }),
        }
    }

    /// The serial backend's settings.
    pub fn serial(&self) -> serial::SerialConfig {
        serial::SerialConfig {
            device: self.device.clone(),
            baud: self.baud,
            n_tactels: self.n_tactels,
            retry_min: Duration::from_millis(self.retry_min_ms),
            retry_max: Duration::from_millis(self.retry_max_ms),
            force_range_n: (self.force_min_n, self.force_max_n),
            silent: Duration::from_millis(self.silent_ms),
        }
    }
}

/// Takes the world's latest sample as a reading captured at `now_ns` (the `sim` backend: the
/// world's forces are the analogue signal, the release is the moment the sampler reads them).
pub fn from_world(world: &TactileSample, now_ns: u64) -> Reading {
    Reading {
        board_seq: 0,
        t_us: world.stamp.origin_ns / 1000,
        n_tactels: world.n_tactels.min(MAX_TACTELS as u32),
        force_n: world.force_n,
        captured_ns: now_ns,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rates_from_50_to_1000_hz_are_accepted() {
        assert!(check_period(Duration::from_millis(10)).is_ok());
        assert!(check_period(Duration::from_millis(20)).is_ok());
        assert!(check_period(Duration::from_millis(1)).is_ok());
        let e = check_period(Duration::from_millis(40)).unwrap_err();
        assert_eq!(e.key, "period");
        assert!(
            e.to_string().contains("25.0 Hz") && e.to_string().contains("50 to 1000 Hz"),
            "{e}"
        );
        assert!(check_period(Duration::from_micros(500)).is_err());
    }

    #[test]
    fn a_reading_becomes_a_sample_stamped_at_capture() {
        let mut force_n = [0.0; MAX_TACTELS];
        force_n[..3].copy_from_slice(&[1.0, 2.0, 3.0]);
        let r = Reading {
            board_seq: 9,
            t_us: 5,
            n_tactels: 3,
            force_n,
            captured_ns: 42,
        };
        let s = r.to_sample();
        assert_eq!((s.stamp.origin_ns, s.n_tactels, s.board_seq), (42, 3, 9));
        assert_eq!(s.forces(), &[1.0, 2.0, 3.0]);
    }

    /// The params of a one-process graph, read as `deftgrip check` reads them.
    fn checked(release: &str, params: &str) -> Result<TactileParams, String> {
        let text = format!(
            "[graph]\nname = \"t\"\nprefix = \"tactile_test\"\n\n[[process]]\nname = \"tactile\"\nkind = \"tactile\"\nbackend = \"serial\"\noutputs = [\"tactile/sample\"]\n{release}\n[process.params]\n{params}\n"
        );
        let g = runtime::Graph::parse(std::path::Path::new("t.toml"), &text, None, 2)
            .map_err(|e| format!("parse: {e}"))?;
        let entry = &g.processes[0];
        g.checked_params::<TactileParams>(entry)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn check_refuses_what_the_sampler_would_refuse() {
        let ok = checked("period = \"10 ms\"", "").expect("the defaults pass");
        assert_eq!(
            (ok.force_min_n, ok.force_max_n, ok.silent_ms),
            (-1.0, 20.0, 100)
        );
        // 25 Hz: the sampler refuses it at start, so check refuses it too.
        let e = checked("period = \"40 ms\"", "").unwrap_err();
        assert!(e.contains("25.0 Hz") && e.contains("50 to 1000 Hz"), "{e}");
        // A release that is not periodic.
        let text = "[graph]\nname = \"t\"\nprefix = \"tactile_test\"\n\n[[process]]\nname = \"tactile\"\nkind = \"tactile\"\nbackend = \"serial\"\noutputs = [\"tactile/sample\"]\nperiod = \"10 ms\"\n";
        let g = runtime::Graph::parse(std::path::Path::new("t.toml"), text, None, 2).unwrap();
        let mut entry = g.processes[0].clone();
        entry.release = runtime::Release::Free;
        let e = runtime::Validate::validate_params(&TactileParams::default(), &entry).unwrap_err();
        assert!(e.message.contains("periodic"), "{e}");
        // A range whose minimum is not below its maximum.
        let e = checked("period = \"10 ms\"", "force_min_n = 5.0\nforce_max_n = 5.0").unwrap_err();
        assert!(
            e.contains("force_min_n") && e.contains("force_min_n < force_max_n"),
            "{e}"
        );
        let e = checked("period = \"10 ms\"", "force_max_n = nan").unwrap_err();
        assert!(e.contains("force_min_n"), "{e}");
        // A bound shorter than two periods would call a healthy board lost.
        let e = checked("period = \"20 ms\"", "silent_ms = 30").unwrap_err();
        assert!(
            e.contains("silent_ms") && e.contains("40 ms or more"),
            "{e}"
        );
        assert!(checked("period = \"20 ms\"", "silent_ms = 40").is_ok());
    }

    #[test]
    fn backend_settings_are_checked() {
        let p = TactileParams::default();
        assert!(p.validate("sim").is_ok());
        assert!(p.validate("serial").is_ok());
        assert_eq!(p.validate("replay").unwrap_err().key, "file");
        assert_eq!(p.validate("usb").unwrap_err().key, "backend");
        let p = TactileParams {
            n_tactels: 1,
            ..TactileParams::default()
        };
        assert_eq!(p.validate("sim").unwrap_err().key, "n_tactels");
    }
}
