//! The `cemd` launcher: one-machine runs with an embedded Zenoh router, expert training,
//! demonstration recording and the quickstart. Components run as child processes of the same
//! executable (`cemd component ...`), so one binary carries the whole system.

pub mod bench;
pub mod cli;
pub mod config;
pub mod demos;
pub mod evaluate;
pub mod node;
pub mod quickstart;
pub mod report;
pub mod router;
pub mod rss;
pub mod security;
pub mod supervisor;
pub mod sweep;
pub mod up;
pub mod zoo;
