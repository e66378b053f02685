//! The safe state: the causes that hold it, the orders (HOLD, freeze the arm, resume) and their
//! repetition, budget violations.

use super::*;

impl Supervisor {
    pub(super) fn add_cause(
        &mut self,
        key: CauseKey,
        reason: SafetyReason,
        process_id: u32,
        _event: u64,
        now: u64,
        wall: u64,
    ) {
        if let Some(c) = self.causes.iter_mut().find(|c| c.key == key) {
            c.reason = reason;
            return;
        }
        let was_safe = !self.causes.is_empty();
        self.causes.push(Cause {
            key,
            reason,
            process_id,
            since_ns: now,
        });
        if !was_safe {
            self.send_orders(now);
            self.log(
                EventKind::Order,
                "safe_state",
                None,
                format!("HOLD and FreezeArm ordered ({})", reason.name()),
                now,
                now,
                wall,
                "actuator holds the grip, arm freezes".into(),
            );
        }
    }

    pub(super) fn clear_cause(&mut self, key: CauseKey, now: u64, wall: u64) {
        let before = self.causes.len();
        self.causes.retain(|c| c.key != key);
        if before > 0 && self.causes.is_empty() {
            self.order(
                SafetyOrderKind::Resume,
                SafetyReason::Recovered,
                SafetyOrder::NO_PROCESS,
                now,
            );
            self.log(
                EventKind::Order,
                "resume",
                None,
                "every fault that caused the safe state is over".into(),
                now,
                now,
                wall,
                "Resume ordered".into(),
            );
        }
        if let CauseKey::Process(i) = key {
            self.degraded.retain(|&d| d != i);
        }
    }

    pub(super) fn clear_chain_causes(&mut self, now: u64, wall: u64) {
        let clear_ns = self.plan.settings.chain_clear_ms * MS;
        let due: Vec<CauseKey> = self
            .causes
            .iter()
            .filter_map(|c| match c.key {
                CauseKey::Chain(k)
                    if self.chains[k]
                        .last_miss_ns
                        .is_some_and(|t| now >= t + clear_ns) =>
                {
                    Some(c.key)
                }
                _ => None,
            })
            .collect();
        for key in due {
            self.clear_cause(key, now, wall);
        }
    }

    pub(super) fn send_orders(&mut self, now: u64) {
        let Some(c) = self.causes.first().copied() else {
            return;
        };
        self.order(
            SafetyOrderKind::Hold,
            c.reason,
            c.process_id,
            c.since_ns.min(now),
        );
        self.order(
            SafetyOrderKind::FreezeArm,
            c.reason,
            c.process_id,
            c.since_ns.min(now),
        );
        self.last_order_ns = now;
    }

    pub(super) fn order(
        &mut self,
        kind: SafetyOrderKind,
        reason: SafetyReason,
        cause: u32,
        origin_ns: u64,
    ) {
        self.orders_sent += 1;
        self.out.push(Action::Order(SafetyOrder {
            stamp: Stamp::captured_at(origin_ns),
            order: kind.code(),
            cause_process: cause,
            reason: reason.code(),
            crc: 0,
        }));
    }

    pub(super) fn repeat_orders(&mut self, now: u64) {
        if !self.causes.is_empty() && now >= self.last_order_ns + ORDER_REPEAT_NS {
            self.send_orders(now);
        }
    }

    pub(super) fn violation(&mut self, v: BudgetViolation) {
        self.violations_sent += 1;
        self.out.push(Action::Violation(v));
    }
}
