//! Policy network: shape, safetensors encoding, forward pass. Owned by the learner-core work.
