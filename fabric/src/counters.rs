//! Message accounting: what arrived, what was accepted, what was refused and why.

use std::collections::BTreeMap;

use serde::Serialize;

/// Counts of received, accepted and dropped messages, with the reasons for drops.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Counters {
    pub received: u64,
    pub accepted: u64,
    pub malformed: u64,
    /// Refusals by reason (the `Display` of the decode error without its numbers).
    pub malformed_by_reason: BTreeMap<String, u64>,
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
}
