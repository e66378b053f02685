//! The zenoh key expressions of a bridged cell.
//!
//! | key | what |
//! |---|---|
//! | `deftgrip/<cell>/<topic>` | every message of a bridged topic (`deftgrip/cell-a/tactile/sample`) |
//! | `deftgrip/<cell>/_bridge/info` | queryable: [`crate::wire::Info`] |
//! | `deftgrip/<cell>/_bridge/status` | published once a second: [`crate::wire::Status`] |
//! | `deftgrip/<cell>/_bridge/ctl` | queryable: signed operator commands ([`crate::auth`]) |
//!
//! `_bridge` is no process name, so it never collides with a topic.

/// The first chunk of every key.
pub const ROOT: &str = "deftgrip";
/// The chunk below the cell name of the bridge's own keys.
pub const BRIDGE: &str = "_bridge";

/// Longest cell name, bytes.
pub const MAX_CELL: usize = 64;

/// A cell name is 1–64 ASCII letters, digits, `_`, `-` and `.`, not starting with `_`: one
/// chunk of a key expression with no wildcard or special character in it.
pub fn check_cell(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > MAX_CELL {
        return Err(format!(
            "\"{name}\" has {} bytes; a cell name has 1–{MAX_CELL}",
            name.len()
        ));
    }
    if name.starts_with('_') {
        return Err(format!(
            "\"{name}\" starts with '_', which the bridge keeps for its own keys"
        ));
    }
    if let Some(c) = name
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.')))
    {
        return Err(format!(
            "\"{name}\" holds {c:?}; a cell name has ASCII letters, digits, '_', '-' and '.'"
        ));
    }
    Ok(())
}

/// `deftgrip/<cell>/<topic>`.
pub fn topic(cell: &str, topic: &str) -> String {
    format!("{ROOT}/{cell}/{topic}")
}

/// Every topic of one cell, or of every cell (`cell = None`): `deftgrip/<cell>/**`.
pub fn all_topics(cell: Option<&str>) -> String {
    format!("{ROOT}/{}/**", cell.unwrap_or("*"))
}

/// `deftgrip/<cell>/_bridge/info`, or of every cell.
pub fn info(cell: Option<&str>) -> String {
    format!("{ROOT}/{}/{BRIDGE}/info", cell.unwrap_or("*"))
}

/// `deftgrip/<cell>/_bridge/status`, or of every cell.
pub fn status(cell: Option<&str>) -> String {
    format!("{ROOT}/{}/{BRIDGE}/status", cell.unwrap_or("*"))
}

/// `deftgrip/<cell>/_bridge/ctl`.
pub fn ctl(cell: &str) -> String {
    format!("{ROOT}/{cell}/{BRIDGE}/ctl")
}

/// What a key names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key<'a> {
    /// A message of `topic` from `cell`.
    Topic {
        /// The cell.
        cell: &'a str,
        /// The topic, `<process>/<what>`.
        topic: &'a str,
    },
    /// One of the bridge's own keys (`info`, `status`, `ctl`).
    Bridge {
        /// The cell.
        cell: &'a str,
        /// What follows `_bridge/`.
        what: &'a str,
    },
}

/// Splits a received key into cell and topic; `None` for a key outside `deftgrip/<cell>/…`.
pub fn parse(key: &str) -> Option<Key<'_>> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let (cell, rest) = rest.split_once('/')?;
    check_cell(cell).ok()?;
    match rest.strip_prefix(BRIDGE).and_then(|r| r.strip_prefix('/')) {
        Some(what) => Some(Key::Bridge { cell, what }),
        None if !rest.is_empty() => Some(Key::Topic { cell, topic: rest }),
        None => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_split_back_into_cell_and_topic() {
        let k = topic("cell-a", "tactile/sample");
        assert_eq!(k, "deftgrip/cell-a/tactile/sample");
        assert_eq!(
            parse(&k),
            Some(Key::Topic {
                cell: "cell-a",
                topic: "tactile/sample"
            })
        );
        assert_eq!(
            parse(&status(Some("c.1"))),
            Some(Key::Bridge {
                cell: "c.1",
                what: "status"
            })
        );
        assert_eq!(parse("deftgrip/cell-a"), None);
        assert_eq!(parse("other/cell-a/tactile/sample"), None);
        assert_eq!(parse("deftgrip/*/tactile/sample"), None);
        assert_eq!(all_topics(None), "deftgrip/*/**");
    }

    #[test]
    fn a_cell_name_is_one_plain_key_chunk() {
        assert_eq!(check_cell("sim-cell"), Ok(()));
        assert_eq!(check_cell("line2.cell_3"), Ok(()));
        for bad in ["", "a/b", "*", "a*", "$x", "_bridge", "é", &"x".repeat(65)] {
            assert!(check_cell(bad).is_err(), "{bad:?} accepted");
        }
    }
}
