//! The console of `deftgrip run`: a line that repeats is shown once, then counted, with one
//! reminder per `every` while it goes on and a total at the end. The run folder's
//! `events.jsonl` keeps every event; the console is for a person reading it.

use std::collections::HashMap;
use std::time::Duration;

/// Repeated lines, condensed.
#[derive(Debug)]
pub struct Condensed {
    every: Duration,
    /// Per distinct line: times seen, times seen when last shown, when last shown.
    seen: HashMap<String, (u64, u64, Duration)>,
    /// Distinct lines in the order they first came.
    order: Vec<String>,
}

impl Condensed {
    /// Reminders of a repeating line at most once per `every`.
    pub fn new(every: Duration) -> Self {
        Condensed {
            every,
            seen: HashMap::new(),
            order: Vec::new(),
        }
    }

    /// What to show for `text` arriving at `at` (since the run began): the line itself the
    /// first time, a reminder with the count once per `every` while it repeats, else nothing.
    pub fn line(&mut self, text: &str, at: Duration) -> Option<String> {
        match self.seen.get_mut(text) {
            None => {
                self.seen.insert(text.to_string(), (1, 1, at));
                self.order.push(text.to_string());
                Some(text.to_string())
            }
            Some((n, shown_at_n, shown)) => {
                *n += 1;
                if at.saturating_sub(*shown) < self.every {
                    return None;
                }
                let since = *n - *shown_at_n;
                *shown_at_n = *n;
                *shown = at;
                Some(format!("{text} (×{since} more since; {n} in all)"))
            }
        }
    }

    /// The totals of every line that repeated after it was last shown.
    pub fn finish(self) -> Vec<String> {
        self.order
            .iter()
            .filter_map(|text| {
                let (n, shown_at_n, _) = self.seen[text];
                (n > shown_at_n).then(|| format!("{text} (×{n} in all; events.jsonl has each)"))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_that_repeats_is_shown_once_reminded_every_period_and_totalled() {
        let mut c = Condensed::new(Duration::from_secs(10));
        let s = Duration::from_secs;
        let deadline = "[event] violation world: deadline counted and warned";
        let other = "[event] restart tactile: exited restarted";
        let mut shown = Vec::new();
        // 83 of the same line over 25 s, one other line once.
        for k in 0..83u64 {
            shown.extend(c.line(deadline, Duration::from_millis(k * 300)));
            if k == 40 {
                shown.extend(c.line(other, s(12)));
            }
        }
        assert_eq!(
            shown,
            [
                deadline.to_string(),
                format!("{deadline} (×34 more since; 35 in all)"),
                other.to_string(),
                format!("{deadline} (×34 more since; 69 in all)"),
            ]
        );
        assert_eq!(
            c.finish(),
            [format!("{deadline} (×83 in all; events.jsonl has each)")]
        );
    }

    #[test]
    fn a_line_seen_once_has_no_total() {
        let mut c = Condensed::new(Duration::from_secs(10));
        assert!(c.line("[event] a", Duration::ZERO).is_some());
        assert!(c.finish().is_empty());
    }
}
