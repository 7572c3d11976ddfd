//! `cargo fuzz run pace`: see `cemd_proto::fuzzing::pace`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = cemd_proto::fuzzing::pace(data);
});
