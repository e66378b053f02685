//! What the report says about the machine it ran on (cores, CPU, kernel, virtualisation, load)
//! and when.

use serde::{Deserialize, Serialize};

/// The machine a report was measured on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Machine {
    /// Online CPUs the benchmark may use.
    pub cores: usize,
    /// `model name` of the first CPU in /proc/cpuinfo.
    pub cpu_model: String,
    /// Kernel release (/proc/sys/kernel/osrelease).
    pub kernel: String,
    /// `true` when the CPU flags carry `hypervisor` (the kernel runs in a virtual machine).
    pub hypervisor_flag: bool,
    /// What `systemd-detect-virt` printed (`none`, `kvm`, `docker`, …), if it could run.
    pub detect_virt: Option<String>,
    /// Total memory, MiB.
    pub memory_mib: u64,
    /// /proc/loadavg when the run started.
    pub load_at_start: String,
}

impl Machine {
    /// Reads the machine description from /proc and `systemd-detect-virt`.
    pub fn probe() -> Machine {
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let meminfo = std::fs::read_to_string("/proc/meminfo").unwrap_or_default();
        Machine {
            cores: std::thread::available_parallelism().map_or(1, std::num::NonZero::get),
            cpu_model: cpu_model(&cpuinfo),
            kernel: read_trimmed("/proc/sys/kernel/osrelease"),
            hypervisor_flag: hypervisor_flag(&cpuinfo),
            detect_virt: detect_virt(),
            memory_mib: mem_total_kib(&meminfo) / 1024,
            load_at_start: load_average(),
        }
    }

    /// One phrase: "virtual machine (hypervisor flag), container: docker", "bare metal", ….
    pub fn virtualisation(&self) -> String {
        let vm = if self.hypervisor_flag {
            "virtual machine (CPU hypervisor flag set)"
        } else {
            "no hypervisor flag"
        };
        match self.detect_virt.as_deref() {
            Some("none") | None => vm.to_string(),
            Some(v) => format!("{vm}; systemd-detect-virt: {v}"),
        }
    }

    /// One line for a report's header: cores, CPU, virtualisation and the load at the start.
    pub fn summary(&self) -> String {
        format!(
            "{} cores, {}, {}, load {}",
            self.cores,
            self.cpu_model,
            self.virtualisation(),
            self.load_at_start
        )
    }
}

fn read_trimmed(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_string())
        .unwrap_or_else(|_| "unknown".into())
}

/// /proc/loadavg now (1, 5, 15 minute averages, runnable/total tasks).
pub fn load_average() -> String {
    let text = read_trimmed("/proc/loadavg");
    text.split_whitespace()
        .take(4)
        .collect::<Vec<_>>()
        .join(" ")
}

fn cpu_model(cpuinfo: &str) -> String {
    cpuinfo
        .lines()
        .find_map(|l| {
            l.strip_prefix("model name")
                .and_then(|r| r.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into())
}

fn hypervisor_flag(cpuinfo: &str) -> bool {
    cpuinfo
        .lines()
        .filter_map(|l| {
            l.strip_prefix("flags")
                .and_then(|r| r.split_once(':'))
                .map(|(_, v)| v)
        })
        .any(|flags| flags.split_whitespace().any(|f| f == "hypervisor"))
}

fn mem_total_kib(meminfo: &str) -> u64 {
    meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemTotal:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

fn detect_virt() -> Option<String> {
    // systemd-detect-virt exits 1 when it finds nothing but still prints "none".
    let out = std::process::Command::new("systemd-detect-virt")
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout).trim().to_string();
    if text.is_empty() { None } else { Some(text) }
}

/// The UTC calendar date `(year, month, day)` of `unix_s` seconds since 1970-01-01
/// (H. Hinnant's `civil_from_days`).
pub fn civil_date(unix_s: u64) -> (i64, u32, u32) {
    let z = (unix_s / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// Today's `YYYY-MM-DD` (UTC).
pub fn today() -> String {
    let unix_s = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    iso_date(unix_s)
}

/// `YYYY-MM-DD` (UTC) of `unix_s`.
pub fn iso_date(unix_s: u64) -> String {
    let (y, m, d) = civil_date(unix_s);
    format!("{y:04}-{m:02}-{d:02}")
}

/// `YYYY-MM-DDTHH:MM:SSZ` of `unix_s`.
pub fn iso_time(unix_s: u64) -> String {
    let s = unix_s % 86_400;
    format!(
        "{}T{:02}:{:02}:{:02}Z",
        iso_date(unix_s),
        s / 3600,
        s % 3600 / 60,
        s % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn civil_dates_match_known_days() {
        assert_eq!(civil_date(0), (1970, 1, 1));
        // 2000-02-29 00:00:00 UTC = 951782400 (a leap day of a century divisible by 400).
        assert_eq!(civil_date(951_782_400), (2000, 2, 29));
        // 2024-12-31 23:59:59 UTC = 1735689599; one second later is 2025-01-01.
        assert_eq!(civil_date(1_735_689_599), (2024, 12, 31));
        assert_eq!(iso_time(1_735_689_600), "2025-01-01T00:00:00Z");
    }

    #[test]
    fn cpuinfo_fields_are_read_from_the_first_cpu() {
        let text = "processor\t: 0\nmodel name\t: Test CPU @ 2.0GHz\nflags\t\t: fpu sse2 hypervisor avx\n\n\
                    processor\t: 1\nmodel name\t: Other\nflags\t\t: fpu\n";
        assert_eq!(cpu_model(text), "Test CPU @ 2.0GHz");
        assert!(hypervisor_flag(text));
        assert!(!hypervisor_flag("flags\t: fpu hypervisorx\n"));
        assert_eq!(mem_total_kib("MemTotal:       24683520 kB\n"), 24_683_520);
    }
}
