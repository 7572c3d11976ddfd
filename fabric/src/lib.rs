//! cemd's Zenoh fabric: how every cemd binary opens its session, publishes and subscribes.
//!
//! - [`session`]: `--connect`, `--listen`, `--mode`, `--zenoh-config`, multicast scouting off unless asked.
//! - [`channel`]: publishers with Block congestion control, subscribers whose callbacks only enqueue.
//! - [`counters`]: received / decoded / dropped counts, published as metrics.
//! - [`signals`]: SIGINT / SIGTERM to a stop flag.
//! - [`logging`]: `tracing` to stderr, colour only on a terminal.
//! - [`settings`]: `--config FILE`, `--set section.key=value`, `--print-config`.

pub mod channel;
pub mod counters;
pub mod logging;
pub mod session;
pub mod settings;
pub mod signals;

pub use channel::{Inbox, Outbox};
pub use counters::Counters;
pub use session::{open_session, FabricError, ZenohArgs};
pub use signals::stop_flag;
