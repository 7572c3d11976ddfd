//! `cargo fuzz run demos_npz`: see `cemd_proto::fuzzing::demos_npz`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = cemd_proto::fuzzing::demos_npz(data);
});
