//! `cargo fuzz run rewarded_batch`: see `cemd_proto::fuzzing::rewarded_batch`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = cemd_proto::fuzzing::rewarded_batch(data);
});
