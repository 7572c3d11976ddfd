//! Message accounting: what arrived, what was accepted, what was refused and why.

use std::collections::BTreeMap;

use cemd_proto::plausible::Implausible;
use serde::Serialize;

/// Counts of received, accepted and dropped messages, with the reasons for drops.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Counters {
    pub received: u64,
    pub accepted: u64,
    pub malformed: u64,
    /// Refusals by reason (the `Display` of the decode error without its numbers).
    pub malformed_by_reason: BTreeMap<String, u64>,
    /// Messages that decoded but hold values no real producer makes (`cemd_proto::plausible`).
    pub implausible: u64,
    /// Those by the rule that refused them (`actions_out_of_bounds`, `step_jump`, ...).
    pub implausible_by_reason: BTreeMap<String, u64>,
}

impl Counters {
    pub fn accept(&mut self) {
        self.received += 1;
        self.accepted += 1;
    }

    /// Records a refused message; the first words of the error name its reason.
    pub fn refuse(&mut self, error: &dyn std::fmt::Display) {
        self.received += 1;
        self.malformed += 1;
        let text = error.to_string();
        let reason: String = text.split(|c: char| c.is_ascii_digit()).next().unwrap_or("").trim().to_string();
        *self.malformed_by_reason.entry(reason).or_default() += 1;
    }

    /// Records a message refused by a plausibility rule, under the rule's name.
    pub fn refuse_implausible(&mut self, why: &Implausible) {
        self.received += 1;
        self.implausible += 1;
        *self.implausible_by_reason.entry(why.reason()).or_default() += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn refusals_are_counted_by_reason() {
        let mut c = Counters::default();
        c.accept();
        c.refuse(&"message has format version 9, this build speaks 1");
        c.refuse(&"message has format version 7, this build speaks 1");
        assert_eq!((c.received, c.accepted, c.malformed), (3, 1, 2));
        assert_eq!(c.malformed_by_reason.get("message has format version"), Some(&2));
    }

    #[test]
    fn implausible_messages_are_counted_apart_by_rule() {
        let mut c = Counters::default();
        c.refuse_implausible(&Implausible::StepJump { expected: 4, found: 9 });
        c.refuse_implausible(&Implausible::StepJump { expected: 5, found: 1 });
        c.refuse_implausible(&Implausible::AfterEpisodeEnd);
        assert_eq!((c.received, c.accepted, c.malformed, c.implausible), (3, 0, 0, 3));
        assert_eq!(c.implausible_by_reason.get("step_jump"), Some(&2));
        assert_eq!(c.implausible_by_reason.get("after_episode_end"), Some(&1));
    }
}
