//! Durations as the graph file writes them: a number and a unit, `"80 ms"`, `"2.5s"`, `"500 us"`.

use std::time::Duration;

/// Units a duration may be written in.
pub const UNITS: &str = "ns, us (or µs), ms, s";

/// Parses `"<number> <unit>"`. A bare number is refused: a budget without a unit is a mistake
/// waiting to happen (is `80` milliseconds or microseconds?).
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.' || c == '_'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let unit = unit.trim();
    if number.is_empty() {
        return Err(format!(
            "\"{text}\" does not start with a number; write e.g. \"80 ms\""
        ));
    }
    let value: f64 = number
        .replace('_', "")
        .parse()
        .map_err(|_| format!("\"{number}\" in \"{text}\" is not a number"))?;
    let scale_ns = match unit {
        "ns" => 1.0,
        "us" | "µs" => 1e3,
        "ms" => 1e6,
        "s" => 1e9,
        "" => {
            return Err(format!(
                "\"{text}\" has no unit; write e.g. \"{number} ms\" (units: {UNITS})"
            ));
        }
        other => {
            return Err(format!(
                "unknown unit \"{other}\" in \"{text}\" (units: {UNITS})"
            ));
        }
    };
    let ns = value * scale_ns;
    if !ns.is_finite() || ns > 3.6e12 {
        return Err(format!("\"{text}\" is longer than an hour"));
    }
    Ok(Duration::from_nanos(ns.round() as u64))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_with_units_parse_to_exact_nanoseconds() {
        assert_eq!(parse_duration("80 ms"), Ok(Duration::from_millis(80)));
        assert_eq!(parse_duration("80ms"), Ok(Duration::from_millis(80)));
        assert_eq!(parse_duration("2.5 s"), Ok(Duration::from_millis(2500)));
        assert_eq!(parse_duration("500 us"), Ok(Duration::from_micros(500)));
        assert_eq!(parse_duration("500 µs"), Ok(Duration::from_micros(500)));
        assert_eq!(parse_duration("1_000 ns"), Ok(Duration::from_nanos(1000)));
    }

    #[test]
    fn a_bare_number_is_refused_with_a_hint() {
        let e = parse_duration("80").unwrap_err();
        assert!(e.contains("has no unit") && e.contains("80 ms"), "{e}");
    }

    #[test]
    fn unknown_units_and_garbage_are_refused() {
        assert!(
            parse_duration("80 min")
                .unwrap_err()
                .contains("unknown unit \"min\"")
        );
        assert!(
            parse_duration("ms")
                .unwrap_err()
                .contains("does not start with a number")
        );
        assert!(
            parse_duration("1.2.3 ms")
                .unwrap_err()
                .contains("is not a number")
        );
        assert!(
            parse_duration("99999 s")
                .unwrap_err()
                .contains("longer than an hour")
        );
    }
}
