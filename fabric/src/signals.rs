//! Clean stops: SIGINT and SIGTERM set a flag that every cemd loop polls.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Installs the process's handler (once) and returns the flag it sets.
pub fn stop_flag() -> Result<Arc<AtomicBool>, ctrlc::Error> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))?;
    Ok(stop)
}
