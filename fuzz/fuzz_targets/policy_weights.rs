//! `cargo fuzz run policy_weights`: see `cemd_proto::fuzzing::policy_weights`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = cemd_proto::fuzzing::policy_weights(data);
});
