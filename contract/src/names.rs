//! Names a graph file gives that end up in paths and iceoryx2 service names: process names (a
//! log file `<run folder>/<name>.log`, a node name), the graph name (the default run folder),
//! backends, and service names (`deftgrip/<prefix>/<topic>`). They are restricted to an
//! alphabet that cannot climb out of a folder or reach into another service: no `.`, no `/`
//! (but between the segments of a service name), no spaces, no control characters.

/// Longest name (process, graph, backend, recorder file), characters.
pub const NAME_MAX: usize = 32;

/// What a name may be, for error messages.
pub const NAME_RULE: &str =
    "1–32 characters of a–z, 0–9, '_' and '-', starting with a letter or a digit";

/// Longest service name, characters.
pub const SERVICE_MAX: usize = 64;

/// What a service name may be, for error messages.
pub const SERVICE_RULE: &str =
    "1–64 characters: segments of a–z, 0–9 and '_' separated by single '/'";

/// Longest chain name (free text shown in reports), characters.
pub const LABEL_MAX: usize = 128;

/// `true` when `name` follows [`NAME_RULE`].
pub fn valid_name(name: &str) -> bool {
    let b = name.as_bytes();
    (1..=NAME_MAX).contains(&b.len())
        && (b[0].is_ascii_lowercase() || b[0].is_ascii_digit())
        && b.iter()
            .all(|&c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == b'_' || c == b'-')
}

/// `true` when `name` follows [`SERVICE_RULE`].
pub fn valid_service_name(name: &str) -> bool {
    (1..=SERVICE_MAX).contains(&name.len())
        && name.split('/').all(|seg| {
            !seg.is_empty()
                && seg
                    .bytes()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == b'_')
        })
}

/// `true` when `label` is 1–[`LABEL_MAX`] characters without control characters (a chain's
/// name is printed in reports and on terminals).
pub fn valid_label(label: &str) -> bool {
    let n = label.chars().count();
    (1..=LABEL_MAX).contains(&n) && !label.chars().any(char::is_control)
}

/// `text` as an error message shows it: quoted, escaped, and cut after 40 characters, so a
/// crafted value of a megabyte or with terminal escapes cannot flood or steer the terminal.
pub fn shown(text: &str) -> String {
    const SHOWN: usize = 40;
    let mut out = String::with_capacity(SHOWN + 8);
    out.push('"');
    for c in text.chars().take(SHOWN) {
        out.extend(c.escape_debug());
    }
    if text.chars().nth(SHOWN).is_some() {
        out.push_str("…\" (");
        out.push_str(&text.chars().count().to_string());
        out.push_str(" characters)");
    } else {
        out.push('"');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_that_could_leave_a_folder_are_refused() {
        for ok in [
            "tactile",
            "slip-test",
            "boiled_egg_a",
            "t42",
            "0",
            &"a".repeat(32),
        ] {
            assert!(valid_name(ok), "{ok}");
        }
        for bad in [
            "",
            "../../x",
            "..",
            ".hidden",
            "a/b",
            "a.b",
            "Tactile",
            "-flag",
            "_x",
            "a b",
            "a\nb",
            "é",
            &"a".repeat(33),
        ] {
            assert!(!valid_name(bad), "{bad:?}");
        }
    }

    #[test]
    fn service_names_are_segments_joined_by_single_slashes() {
        for ok in ["slip/state", "grasp/grip_command", "a", "a/b/c"] {
            assert!(valid_service_name(ok), "{ok}");
        }
        for bad in [
            "",
            "/slip",
            "slip/",
            "slip//state",
            "../state",
            "slip/st ate",
            "Slip/state",
            "slip-state",
            &format!("a/{}", "b".repeat(63)),
        ] {
            assert!(!valid_service_name(bad), "{bad:?}");
        }
    }

    #[test]
    fn labels_are_bounded_and_free_of_control_characters() {
        assert!(valid_label("ping → echo"));
        assert!(!valid_label(""));
        assert!(!valid_label("a\u{1b}[2Jb"));
        assert!(valid_label(&"é".repeat(128)));
        assert!(!valid_label(&"é".repeat(129)));
    }

    #[test]
    fn shown_text_is_quoted_escaped_and_cut() {
        assert_eq!(shown("../../x"), "\"../../x\"");
        assert_eq!(shown("a\nb\u{1b}"), "\"a\\nb\\u{1b}\"");
        let long = shown(&"x".repeat(1_000_000));
        assert_eq!(
            long,
            format!("\"{}…\" (1000000 characters)", "x".repeat(40))
        );
    }
}
