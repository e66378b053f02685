//! Helpers shared by the integration suites: finding the process binaries, and a graph run
//! under its own isolation prefix with a watchdog.

use std::path::{Path, PathBuf};

/// The folder with the workspace's binaries: `DEFTGRIP_BIN_DIR` (the launch script sets it),
/// else the profile folder this test runs from. Fails with a clear message when `name` is not
/// there, instead of a confusing spawn error later.
pub fn bin(name: &str) -> PathBuf {
    let dir = runtime::spawn::bin_dir();
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} not found: build the binaries first (cargo build --release --workspace --bins, \
         or ./launch/deftgrip test, which does)",
        path.display()
    );
    path
}

/// The repository's root folder.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the repository")
        .to_path_buf()
}

/// A free TCP port on 127.0.0.1 (bound, read, released: a server binds it moments later).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("an ephemeral port on 127.0.0.1")
}

/// A prefix no other test uses.
pub fn unique_prefix(tag: &str) -> String {
    format!("{tag}_{}", std::process::id())
}

/// `launch/graphs/sim-cell.toml` with the params of some processes changed: `edit` gets each
/// process's kind and its `[process.params]` table. Written to `dir/name`; returns the path.
pub fn sim_cell_variant(
    dir: &Path,
    name: &str,
    mut edit: impl FnMut(&str, &mut toml::Table),
) -> PathBuf {
    let text = std::fs::read_to_string(repo_root().join("launch/graphs/sim-cell.toml"))
        .expect("launch/graphs/sim-cell.toml is readable");
    let mut graph: toml::Table = toml::from_str(&text).expect("sim-cell.toml parses");
    for p in graph["process"]
        .as_array_mut()
        .expect("sim-cell.toml has [[process]] entries")
    {
        let p = p.as_table_mut().expect("a [[process]] is a table");
        let kind = p["kind"].as_str().unwrap_or_default().to_string();
        if let Some(params) = p.get_mut("params").and_then(|v| v.as_table_mut()) {
            edit(&kind, params);
        }
    }
    let path = dir.join(name);
    std::fs::write(
        &path,
        toml::to_string(&graph).expect("the graph serialises"),
    )
    .expect("the test folder is writable");
    path
}
