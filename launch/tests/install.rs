//! `deftgrip install` writes a unit for the shipped cells that `systemd-analyze verify` accepts
//! (when it is installed), prints both files and writes nothing with `--dry-run`, and refuses
//! root and an incomplete binaries' folder with a message that says what to do.
//!
//! The unit points at the real binaries, which `systemd-analyze verify` checks: they must be
//! built (`cargo build --release --workspace --bins`); they are looked up in
//! `DEFTGRIP_BIN_DIR`, else beside `deftgrip`.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn bin_dir() -> PathBuf {
    let dir = std::env::var_os("DEFTGRIP_BIN_DIR").map_or_else(
        || {
            Path::new(env!("CARGO_BIN_EXE_deftgrip"))
                .parent()
                .unwrap()
                .to_path_buf()
        },
        PathBuf::from,
    );
    let supervisor = dir.join("deftgrip-supervisor");
    assert!(
        supervisor.is_file(),
        "{} not found: build the binaries first (cargo build --release --workspace --bins)",
        supervisor.display()
    );
    dir
}

/// This test's user: a unit may run as root only with `--allow-root`, which these tests give.
fn me() -> String {
    let out = Command::new("id").arg("-un").output().unwrap();
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

fn install(args: &[&str], dirs: &Path) -> Output {
    let bins = bin_dir();
    Command::new(env!("CARGO_BIN_EXE_deftgrip"))
        .current_dir(repo_root())
        .arg("install")
        .args(args)
        .arg("--bin-dir")
        .arg(&bins)
        .arg("--working-dir")
        .arg(dirs)
        .arg("--unit-dir")
        .arg(dirs.join("units"))
        .arg("--udev-dir")
        .arg(dirs.join("udev"))
        .env_remove("DEFTGRIP_PREFIX")
        .env_remove("SUDO_USER")
        .output()
        .unwrap()
}

fn text(out: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

fn dirs() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    for sub in ["units", "udev"] {
        std::fs::create_dir(dir.path().join(sub)).unwrap();
    }
    dir
}

/// The value of the one `key=` line of `unit`.
fn value<'a>(unit: &'a str, key: &str) -> &'a str {
    let found: Vec<&str> = unit
        .lines()
        .filter_map(|l| l.strip_prefix(&format!("{key}=")))
        .collect();
    assert_eq!(found.len(), 1, "{key}= in\n{unit}");
    found[0]
}

/// `systemd-analyze verify` on `unit`: it must exit 0 and print nothing (it prints and still
/// exits 0 for unknown keys and values it ignores). When it is not installed, says so.
fn verify(unit: &Path) {
    let Ok(out) = Command::new("systemd-analyze")
        .arg("verify")
        .arg(unit)
        .output()
    else {
        // Straight to standard error, so that the skip shows although the test passes.
        let _ = writeln!(
            std::io::stderr(),
            "SKIPPED systemd-analyze verify of {}: systemd-analyze is not installed (Debian package systemd)",
            unit.display()
        );
        return;
    };
    let said = text(&out);
    assert!(
        out.status.success() && said.trim().is_empty(),
        "systemd-analyze verify {} refused or warned:\n{said}\n{}",
        unit.display(),
        std::fs::read_to_string(unit).unwrap()
    );
}

fn installs_and_verifies(graph: &str, unit_name: &str, rtprio: &str, processes: u64) {
    let dir = dirs();
    let graph_file = repo_root().join("launch/graphs").join(graph);
    let out = install(
        &[
            "--graph",
            graph_file.to_str().unwrap(),
            "--user",
            &me(),
            "--allow-root",
        ],
        dir.path(),
    );
    assert!(out.status.success(), "{}", text(&out));
    let path = dir.path().join("units").join(unit_name);
    let unit = std::fs::read_to_string(&path).unwrap();
    let bins = std::fs::canonicalize(bin_dir()).unwrap();
    let graph_abs = std::fs::canonicalize(&graph_file).unwrap();
    assert_eq!(value(&unit, "User"), me());
    assert_eq!(
        value(&unit, "ExecStart"),
        format!(
            "{}/deftgrip-supervisor --graph {} --bin-dir {}",
            bins.display(),
            graph_abs.display(),
            bins.display()
        )
    );
    assert_eq!(
        value(&unit, "WorkingDirectory"),
        std::fs::canonicalize(dir.path())
            .unwrap()
            .display()
            .to_string()
    );
    assert_eq!(value(&unit, "LimitRTPRIO"), rtprio);
    assert_eq!(value(&unit, "LimitMEMLOCK"), "infinity");
    assert_eq!(value(&unit, "Restart"), "on-failure");
    assert_eq!(value(&unit, "KillSignal"), "SIGTERM");
    // Every process of the graph gets the supervisor's default grace of 2 s, and 10 s more.
    assert_eq!(
        value(&unit, "TimeoutStopSec"),
        format!("{}s", processes * 2 + 10)
    );
    let rules = std::fs::read_to_string(dir.path().join("udev/99-deftgrip-serial.rules")).unwrap();
    assert!(rules.contains("ATTR{latency_timer}=\"1\""), "{rules}");
    let said = text(&out);
    for step in [
        "udevadm control --reload",
        "systemctl daemon-reload",
        &format!("systemctl enable --now {unit_name}"),
    ] {
        assert!(said.contains(step), "no {step:?} in\n{said}");
    }
    verify(&path);
}

#[test]
fn the_t42_cells_unit_has_its_keys_and_passes_systemd_analyze() {
    installs_and_verifies("t42-cell.toml", "deftgrip-t42-cell.service", "86", 7);
}

#[test]
fn the_sim_cells_unit_has_its_keys_and_passes_systemd_analyze() {
    installs_and_verifies("sim-cell.toml", "deftgrip-sim-cell.service", "86", 11);
}

#[test]
fn a_dry_run_prints_both_files_and_writes_nothing() {
    let dir = dirs();
    let out = install(
        &[
            "--graph",
            "launch/graphs/sim-cell.toml",
            "--user",
            &me(),
            "--allow-root",
            "--dry-run",
            "--name",
            "cell",
        ],
        dir.path(),
    );
    let said = text(&out);
    assert!(out.status.success(), "{said}");
    let units = dir.path().join("units");
    assert!(
        said.contains(&format!("# {}/cell.service", units.display())),
        "{said}"
    );
    assert!(said.contains("ExecStart="), "{said}");
    assert!(said.contains("ATTRS{idVendor}==\"0403\""), "{said}");
    assert!(said.contains("nothing was written"), "{said}");
    for sub in ["units", "udev"] {
        let left: Vec<_> = std::fs::read_dir(dir.path().join(sub)).unwrap().collect();
        assert!(left.is_empty(), "{sub}: {left:?}");
    }
}

#[test]
fn root_is_refused_without_allow_root() {
    let dir = dirs();
    let out = install(
        &["--graph", "launch/graphs/smoke.toml", "--user", "root"],
        dir.path(),
    );
    assert!(!out.status.success());
    let said = text(&out);
    assert!(
        said.contains("would run as root (root, uid 0); refused") && said.contains("--allow-root"),
        "{said}"
    );
}

#[test]
fn a_bin_dir_without_the_graphs_binaries_is_refused_naming_them() {
    let dir = dirs();
    let empty = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_deftgrip"))
        .current_dir(repo_root())
        .args([
            "install",
            "--graph",
            "launch/graphs/smoke.toml",
            "--dry-run",
        ])
        .args(["--user", &me(), "--allow-root", "--bin-dir"])
        .arg(empty.path())
        .arg("--working-dir")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let said = text(&out);
    assert!(
        said.contains(
            "deftgrip-supervisor, deftgrip-smoke-producer, deftgrip-smoke-consumer not found there"
        ),
        "{said}"
    );
    assert!(said.contains("--bin-dir"), "{said}");
}

#[test]
fn a_broken_graph_is_refused_with_the_message_of_deftgrip_check() {
    let dir = dirs();
    let out = install(
        &[
            "--graph",
            "launch/tests/graphs/unknown_kind.toml",
            "--user",
            &me(),
            "--allow-root",
        ],
        dir.path(),
    );
    assert!(!out.status.success());
    let said = text(&out);
    assert!(
        said.contains("process[0].kind: unknown process kind \"tactle\""),
        "{said}"
    );
    assert!(
        std::fs::read_dir(dir.path().join("units"))
            .unwrap()
            .next()
            .is_none()
    );
}
