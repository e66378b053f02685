//! Hop and chain latencies from the stamps, against the graph's budgets.

use super::*;

impl Supervisor {
    pub(super) fn measure(&mut self, topic: usize, stamp: &Stamp, now: u64, wall: u64) {
        let mut measured = std::mem::take(&mut self.measured);
        measured.clear();
        self.latencies.measure(topic, stamp, &mut measured);
        for m in &measured {
            if !m.miss {
                continue;
            }
            match m.kind {
                Span::Hop => self.hop_miss(m, stamp),
                Span::State => self.state_miss(m, stamp),
                Span::Chain => self.chain_miss(m, stamp, now, wall),
            }
        }
        self.measured = measured;
    }

    pub(super) fn hop_miss(&mut self, m: &Measured, stamp: &Stamp) {
        let budget = self
            .plan
            .hop_budget_ns(&self.plan.hops[m.index])
            .unwrap_or(0);
        self.violation(BudgetViolation {
            stamp: Stamp::captured_at(stamp.origin_ns),
            subject: m.index as u32,
            kind: ViolationKind::Hop.code(),
            latency_ns: m.latency_ns,
            budget_ns: budget,
            cause_seq: stamp.seq,
        });
    }

    pub(super) fn state_miss(&mut self, m: &Measured, stamp: &Stamp) {
        let budget = self.plan.hops[m.index].state_budget_ns.unwrap_or(0);
        self.violation(BudgetViolation {
            stamp: Stamp::captured_at(stamp.origin_ns),
            subject: m.index as u32,
            kind: ViolationKind::StateAge.code(),
            latency_ns: m.latency_ns,
            budget_ns: budget,
            cause_seq: stamp.seq,
        });
    }

    pub(super) fn chain_miss(&mut self, m: &Measured, stamp: &Stamp, now: u64, wall: u64) {
        let (c, latency) = (m.index, m.latency_ns);
        let chain = &self.plan.chains[c];
        let (budget_ns, on_miss, name) = (chain.budget_ns, chain.on_miss, chain.name.clone());
        self.chains[c].last_miss_ns = Some(now);
        self.violation(BudgetViolation {
            stamp: Stamp::captured_at(stamp.origin_ns),
            subject: c as u32,
            kind: ViolationKind::Chain.code(),
            latency_ns: latency,
            budget_ns,
            cause_seq: stamp.seq,
        });
        if on_miss == OnMiss::Count {
            return;
        }
        let st = &mut self.chains[c];
        let due = st.last_log_ns.is_none_or(|l| now >= l + LOG_EVERY_NS);
        if !due {
            st.unlogged += 1;
            return;
        }
        let more = std::mem::take(&mut st.unlogged);
        st.last_log_ns = Some(now);
        let reaction = if on_miss == OnMiss::SafeState {
            "HOLD + freeze arm until the chain is within budget again"
        } else {
            "warned"
        };
        let id = self.log(
            EventKind::Violation,
            "chain_budget",
            None,
            format!(
                "chain \"{name}\": {:.3} ms > budget {:.3} ms (seq {}){}",
                latency as f64 / 1e6,
                budget_ns as f64 / 1e6,
                stamp.seq,
                if more > 0 {
                    format!("; {more} more miss(es) since the last line")
                } else {
                    String::new()
                }
            ),
            stamp.origin_ns + budget_ns,
            now,
            wall,
            reaction.into(),
        );
        if on_miss == OnMiss::SafeState {
            self.add_cause(
                CauseKey::Chain(c),
                SafetyReason::BudgetMissed,
                SafetyOrder::NO_PROCESS,
                id,
                now,
                wall,
            );
        }
    }
}
