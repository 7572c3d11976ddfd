//! `cargo fuzz run transition_batch`: see `cemd_proto::fuzzing::transition_batch`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = cemd_proto::fuzzing::transition_batch(data);
});
