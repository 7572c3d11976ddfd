//! `cargo fuzz run checkpoint --features heavy`: a learner checkpoint, as `cemd up --resume` and the
//! learner's restart load it. The input is `[u32 LE length of state.json][state.json][networks.safetensors]`.
#![no_main]

use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

fn dir() -> &'static std::path::Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| tempfile::tempdir().expect("a temporary directory")).path()
}

fuzz_target!(|data: &[u8]| {
    let Some((len, rest)) = data.split_first_chunk::<4>() else { return };
    let len = (u32::from_le_bytes(*len) as usize).min(rest.len());
    let (state, networks) = rest.split_at(len);
    std::fs::write(dir().join("state.json"), state).expect("writing state.json");
    std::fs::write(dir().join("networks.safetensors"), networks).expect("writing networks.safetensors");
    let _ = cemd_learner::Learner::load_checkpoint(dir());
});
