//! Demonstrations file format (NPZ). Owned by the reward-core work.
