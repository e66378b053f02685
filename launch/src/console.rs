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

    /// What to show for a line of kind `key` arriving at `at` (since the run began): `text`
    /// the first time, a reminder with the count of `key` once per `every` while it repeats,
    /// else nothing.
    pub fn line(&mut self, key: &str, text: &str, at: Duration) -> Option<String> {
        match self.seen.get_mut(key) {
            None => {
                self.seen.insert(key.to_string(), (1, 1, at));
                self.order.push(key.to_string());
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
                Some(format!("{key} (×{since} more since; {n} in all)"))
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

/// One event line of the supervisor (`EVENT {json}`), the fields the console uses.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(default)]
pub struct EventFields {
    /// `fault`, `violation`, `order`, `security`, `recovered`, `info`, `grip`.
    pub kind: String,
    /// Short tag: `died`, `deadline`, `raise`, …
    pub what: String,
    /// Process concerned.
    pub process: Option<String>,
    /// Details in words.
    pub detail: String,
    /// What the supervisor did about it.
    pub reaction: String,
}

/// Info events the console leaves to `events.jsonl`: the run's start and stop say them.
const QUIET_INFO: &[&str] = &["started", "stopping", "stopped", "exited"];

/// The console of `deftgrip run`: progress of the picks (on a terminal a status line that the
/// next phase overwrites; one line per finished pick either way), the supervisor's events
/// folded per kind, process and tag (the first shown with its detail, repeats counted, a
/// reminder every `every`, totals at the end), the grasp's grip decisions only as totals.
#[derive(Debug)]
pub struct Console {
    tty: bool,
    status: bool,
    events: Condensed,
    grip: Vec<(String, u64)>,
}

impl Console {
    /// A console on standard error; `tty` when it is a terminal (status lines overwrite).
    pub fn new(tty: bool, every: Duration) -> Self {
        Console {
            tty,
            status: false,
            events: Condensed::new(every),
            grip: Vec::new(),
        }
    }

    /// What to print for `text`, as one or more whole lines (ending the status line first).
    fn permanent(&mut self, text: &str) -> String {
        let clear = if std::mem::take(&mut self.status) {
            "\r\x1b[K"
        } else {
            ""
        };
        format!("{clear}{text}\n")
    }

    /// A phase of the current pick: the status line on a terminal, nothing otherwise.
    pub fn phase(&mut self, text: &str) -> String {
        if !self.tty {
            return String::new();
        }
        self.status = true;
        format!("\r\x1b[K{text}")
    }

    /// A finished pick: a line of its own.
    pub fn pick(&mut self, text: &str) -> String {
        self.permanent(text)
    }

    /// A supervisor event, folded.
    pub fn event(&mut self, e: &EventFields, at: Duration) -> String {
        let who = e.process.as_deref().unwrap_or("graph");
        if e.kind == "grip" {
            match self.grip.iter_mut().find(|(w, _)| *w == e.what) {
                Some((_, n)) => *n += 1,
                None => self.grip.push((e.what.clone(), 1)),
            }
            return String::new();
        }
        if e.kind == "info" && QUIET_INFO.contains(&e.what.as_str()) {
            return String::new();
        }
        let key = format!("[{}] {who}: {}", e.kind, e.what);
        let mut text = key.clone();
        for part in [&e.detail, &e.reaction] {
            if !part.is_empty() {
                text.push_str(" — ");
                text.push_str(part);
            }
        }
        match self.events.line(&key, &text, at) {
            Some(shown) => self.permanent(&shown),
            None => String::new(),
        }
    }

    /// Any other line.
    pub fn line(&mut self, text: &str) -> String {
        self.permanent(text)
    }

    /// The totals: repeated events, and the grip decisions.
    pub fn finish(self) -> Vec<String> {
        let mut out = self.events.finish();
        if !self.grip.is_empty() {
            let words: Vec<String> = self.grip.iter().map(|(w, n)| format!("{w} {n}")).collect();
            out.push(format!(
                "grip decisions of the grasp: {} (events.jsonl has each)",
                words.join(", ")
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(kind: &str, process: &str, what: &str, detail: &str) -> EventFields {
        EventFields {
            kind: kind.into(),
            what: what.into(),
            process: Some(process.into()),
            detail: detail.into(),
            reaction: String::new(),
        }
    }

    #[test]
    fn the_console_folds_events_per_kind_process_and_tag_and_totals_grip_decisions() {
        let mut c = Console::new(false, Duration::from_secs(10));
        let t = Duration::from_millis;
        let mut out = String::new();
        out += &c.event(&event("info", "world", "started", "pid 1"), t(0));
        for k in 0..50u64 {
            // The detail changes each time (a count, a lateness): still one kind of event.
            out += &c.event(
                &event("violation", "tactile", "deadline", &format!("{k} miss(es)")),
                t(100 * k),
            );
            out += &c.event(&event("grip", "grasp", "raise", ""), t(100 * k));
        }
        out += &c.event(&event("grip", "grasp", "window", ""), t(6000));
        out += &c.event(&event("fault", "slip", "died", "signal 9"), t(6000));
        assert_eq!(
            out,
            "[violation] tactile: deadline — 0 miss(es)\n[fault] slip: died — signal 9\n"
        );
        assert_eq!(
            c.finish(),
            [
                "[violation] tactile: deadline (×50 in all; events.jsonl has each)".to_string(),
                "grip decisions of the grasp: raise 50, window 1 (events.jsonl has each)"
                    .to_string(),
            ]
        );
    }

    #[test]
    fn on_a_terminal_a_phase_is_a_status_line_the_next_line_replaces() {
        let mut c = Console::new(true, Duration::from_secs(10));
        assert_eq!(
            c.phase("pick 1/2 tofu_a: grasp"),
            "\r\x1b[Kpick 1/2 tofu_a: grasp"
        );
        assert_eq!(
            c.pick("pick 1/2 tofu_a: placed"),
            "\r\x1b[Kpick 1/2 tofu_a: placed\n"
        );
        // No status line shown: nothing to clear.
        assert_eq!(c.line("done"), "done\n");
        // Off a terminal phases are not printed at all.
        let mut c = Console::new(false, Duration::from_secs(10));
        assert_eq!(c.phase("pick 1/2 tofu_a: grasp"), "");
        assert_eq!(
            c.pick("pick 1/2 tofu_a: placed"),
            "pick 1/2 tofu_a: placed\n"
        );
    }

    #[test]
    fn a_line_that_repeats_is_shown_once_reminded_every_period_and_totalled() {
        let mut c = Condensed::new(Duration::from_secs(10));
        let s = Duration::from_secs;
        let deadline = "[event] violation world: deadline counted and warned";
        let other = "[event] restart tactile: exited restarted";
        let mut shown = Vec::new();
        // 83 of the same line over 25 s, one other line once.
        for k in 0..83u64 {
            shown.extend(c.line(deadline, deadline, Duration::from_millis(k * 300)));
            if k == 40 {
                shown.extend(c.line(other, other, s(12)));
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
        assert!(c.line("[event] a", "[event] a", Duration::ZERO).is_some());
        assert!(c.finish().is_empty());
    }
}
