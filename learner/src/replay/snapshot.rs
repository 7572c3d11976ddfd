//! The replay buffer on disk, for an exact resume: every column of the occupied slots, the ring's
//! cursor, the episode links and the open streams, in one safetensors file whose metadata holds the
//! layout and a checksum of the payload. A resumed learner samples from exactly the slots the
//! uninterrupted one would have.

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use super::ReplayBuffer;

const FORMAT: &str = "cemd.replay";
const FORMAT_VERSION: u32 = 1;

/// Why a replay file was refused.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("replay file {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("replay file {path} is not a cemd replay snapshot: {reason}")]
    Malformed { path: String, reason: String },
    #[error("replay file {path} does not fit this learner: {reason}")]
    Mismatch { path: String, reason: String },
}

#[derive(Serialize, Deserialize)]
struct Layout {
    format_version: u32,
    capacity: usize,
    obs_dim: usize,
    act_dim: usize,
    len: usize,
    cursor: usize,
    open_streams: usize,
    /// Pushes ever made and training episodes ended (absent from snapshots of earlier builds,
    /// which did not count them: then `len` and 0).
    #[serde(default)]
    pushed: Option<u64>,
    #[serde(default)]
    episodes_ended: u64,
    /// FNV-1a of every column's bytes in name order.
    checksum: u64,
}

fn le<T: Copy, const N: usize>(v: &[T], to: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    v.iter().flat_map(|&x| to(x)).collect()
}

impl ReplayBuffer {
    /// The columns of the occupied slots (`0..len`: the ring fills slot 0 first and, once full,
    /// every slot is occupied), by name, as (dtype, shape, little-endian bytes).
    fn columns(&self) -> Vec<(&'static str, Dtype, Vec<usize>, Vec<u8>)> {
        let n = self.len;
        let (o, a) = (self.obs_dim, self.act_dim);
        let f32s = |v: &[f32]| le(v, f32::to_le_bytes);
        let mut streams: Vec<(&(u32, u64), &u32)> = self.last_slot.iter().collect();
        streams.sort();
        let stream_actor: Vec<u32> = streams.iter().map(|(k, _)| k.0).collect();
        let stream_episode: Vec<u64> = streams.iter().map(|(k, _)| k.1).collect();
        let stream_slot: Vec<u32> = streams.iter().map(|(_, &s)| s).collect();
        let s = streams.len();
        vec![
            ("action", Dtype::F32, vec![n, a], f32s(&self.action[..n * a])),
            ("actor", Dtype::U32, vec![n], le(&self.actor[..n], u32::to_le_bytes)),
            ("env_reward", Dtype::F32, vec![n], f32s(&self.env_reward[..n])),
            ("episode", Dtype::U64, vec![n], le(&self.episode[..n], u64::to_le_bytes)),
            ("next_obs", Dtype::F32, vec![n, o], f32s(&self.next_obs[..n * o])),
            ("next_slot", Dtype::U32, vec![n], le(&self.next_slot[..n], u32::to_le_bytes)),
            ("obs", Dtype::F32, vec![n, o], f32s(&self.obs[..n * o])),
            ("r_g", Dtype::F32, vec![n], f32s(&self.r_g[..n])),
            ("r_ub", Dtype::F32, vec![n], f32s(&self.r_ub[..n])),
            ("step", Dtype::U32, vec![n], le(&self.step[..n], u32::to_le_bytes)),
            ("stream_actor", Dtype::U32, vec![s], le(&stream_actor, u32::to_le_bytes)),
            ("stream_episode", Dtype::U64, vec![s], le(&stream_episode, u64::to_le_bytes)),
            ("stream_slot", Dtype::U32, vec![s], le(&stream_slot, u32::to_le_bytes)),
            ("terminal", Dtype::U8, vec![n], self.terminal[..n].iter().map(|&t| t as u8).collect()),
        ]
    }

    /// The snapshot's bytes (see the module doc).
    pub fn snapshot(&self) -> Vec<u8> {
        let columns = self.columns();
        let mut checksum_input = Vec::new();
        for (_, _, _, bytes) in &columns {
            checksum_input.extend_from_slice(&cemd_proto::durable::fnv1a64(bytes).to_le_bytes());
        }
        let layout = Layout {
            format_version: FORMAT_VERSION,
            capacity: self.capacity,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            len: self.len,
            cursor: self.cursor,
            open_streams: self.last_slot.len(),
            pushed: Some(self.pushed),
            episodes_ended: self.episodes_ended,
            checksum: cemd_proto::durable::fnv1a64(&checksum_input),
        };
        let views: Vec<(&str, TensorView<'_>)> = columns
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                (*name, TensorView::new(*dtype, shape.clone(), bytes).expect("shape and bytes agree"))
            })
            .collect();
        let metadata = HashMap::from([(
            FORMAT.to_string(),
            serde_json::to_string(&layout).expect("a struct of integers serialises"),
        )]);
        safetensors::serialize(views, Some(metadata)).expect("serialising in-memory columns cannot fail")
    }

    /// Writes the snapshot to `path` atomically and durably.
    pub fn save(&self, path: &Path) -> Result<(), SnapshotError> {
        cemd_proto::durable::write_atomic(path, &self.snapshot())
            .map_err(|source| SnapshotError::Io { path: path.display().to_string(), source })
    }

    /// Reads a snapshot written by [`ReplayBuffer::save`] into a buffer of `capacity` slots of the
    /// given dimensions; anything else (another layout, a torn or altered file) is refused.
    pub fn load(path: &Path, capacity: usize, obs_dim: usize, act_dim: usize) -> Result<Self, SnapshotError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| SnapshotError::Io { path: name.clone(), source })?;
        let malformed = |reason: String| SnapshotError::Malformed { path: name.clone(), reason };
        let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| malformed(e.to_string()))?;
        let entry = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(FORMAT))
            .ok_or_else(|| malformed(format!("no `{FORMAT}` metadata")))?;
        let layout: Layout = serde_json::from_str(entry).map_err(|e| malformed(e.to_string()))?;
        if layout.format_version != FORMAT_VERSION {
            return Err(malformed(format!(
                "format version {} (this build reads {FORMAT_VERSION})",
                layout.format_version
            )));
        }
        let mut buf = ReplayBuffer::new(capacity, obs_dim, act_dim);
        if (layout.capacity, layout.obs_dim, layout.act_dim) != (buf.capacity, obs_dim, act_dim) {
            return Err(SnapshotError::Mismatch {
                path: name.clone(),
                reason: format!(
                    "it holds capacity {} / obs {} / act {}, the learner has {} / {} / {}",
                    layout.capacity, layout.obs_dim, layout.act_dim, buf.capacity, obs_dim, act_dim
                ),
            });
        }
        if layout.len > buf.capacity
            || layout.cursor >= buf.capacity
            || (layout.len < buf.capacity && layout.cursor != layout.len)
        {
            return Err(malformed(format!(
                "len {} / cursor {} for capacity {}",
                layout.len, layout.cursor, buf.capacity
            )));
        }
        let tensors = SafeTensors::deserialize(&bytes).map_err(|e| malformed(e.to_string()))?;
        let (n, s) = (layout.len, layout.open_streams);
        let mut checksum_input = Vec::new();
        let mut column = |col: &str, dtype: Dtype, shape: Vec<usize>| -> Result<Vec<u8>, SnapshotError> {
            let view = tensors.tensor(col).map_err(|_| malformed(format!("column `{col}` is missing")))?;
            if view.dtype() != dtype || view.shape() != shape.as_slice() {
                return Err(malformed(format!(
                    "column `{col}` is {:?} {:?}, expected {dtype:?} {shape:?}",
                    view.dtype(),
                    view.shape()
                )));
            }
            let data: Cow<'_, [u8]> = Cow::Borrowed(view.data());
            checksum_input.extend_from_slice(&cemd_proto::durable::fnv1a64(&data).to_le_bytes());
            Ok(data.into_owned())
        };
        let f32s = |b: Vec<u8>| -> Vec<f32> {
            b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect()
        };
        let u32s = |b: Vec<u8>| -> Vec<u32> {
            b.chunks_exact(4).map(|c| u32::from_le_bytes(c.try_into().expect("4 bytes"))).collect()
        };
        let u64s = |b: Vec<u8>| -> Vec<u64> {
            b.chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes"))).collect()
        };
        let (o, a) = (obs_dim, act_dim);
        // Read in the name order `columns` writes, so the checksum sees the same sequence.
        let action = f32s(column("action", Dtype::F32, vec![n, a])?);
        let actor = u32s(column("actor", Dtype::U32, vec![n])?);
        let env_reward = f32s(column("env_reward", Dtype::F32, vec![n])?);
        let episode = u64s(column("episode", Dtype::U64, vec![n])?);
        let next_obs = f32s(column("next_obs", Dtype::F32, vec![n, o])?);
        let next_slot = u32s(column("next_slot", Dtype::U32, vec![n])?);
        let obs = f32s(column("obs", Dtype::F32, vec![n, o])?);
        let r_g = f32s(column("r_g", Dtype::F32, vec![n])?);
        let r_ub = f32s(column("r_ub", Dtype::F32, vec![n])?);
        let step = u32s(column("step", Dtype::U32, vec![n])?);
        let stream_actor = u32s(column("stream_actor", Dtype::U32, vec![s])?);
        let stream_episode = u64s(column("stream_episode", Dtype::U64, vec![s])?);
        let stream_slot = u32s(column("stream_slot", Dtype::U32, vec![s])?);
        let terminal = column("terminal", Dtype::U8, vec![n])?;
        if cemd_proto::durable::fnv1a64(&checksum_input) != layout.checksum {
            return Err(malformed("the checksum does not match its columns (a torn or altered file)".into()));
        }
        let finite = [&action, &env_reward, &next_obs, &obs, &r_g, &r_ub];
        if finite.iter().any(|c| c.iter().any(|x| !x.is_finite())) {
            return Err(malformed("a column holds a non-finite value".into()));
        }
        if next_slot.iter().any(|&l| l != super::NO_LINK && l as usize >= n)
            || stream_slot.iter().any(|&l| l as usize >= n)
            || terminal.iter().any(|&t| t > 1)
        {
            return Err(malformed("a link, open stream or terminal flag points outside the buffer".into()));
        }
        buf.action[..n * a].copy_from_slice(&action);
        buf.actor[..n].copy_from_slice(&actor);
        buf.env_reward[..n].copy_from_slice(&env_reward);
        buf.episode[..n].copy_from_slice(&episode);
        buf.next_obs[..n * o].copy_from_slice(&next_obs);
        buf.next_slot[..n].copy_from_slice(&next_slot);
        buf.obs[..n * o].copy_from_slice(&obs);
        buf.r_g[..n].copy_from_slice(&r_g);
        buf.r_ub[..n].copy_from_slice(&r_ub);
        buf.step[..n].copy_from_slice(&step);
        for (slot, &t) in terminal.iter().enumerate() {
            buf.terminal[slot] = t == 1;
        }
        buf.last_slot = stream_actor
            .into_iter()
            .zip(stream_episode)
            .zip(stream_slot)
            .collect::<HashMap<(u32, u64), u32>>();
        buf.len = n;
        buf.cursor = layout.cursor;
        buf.pushed = layout.pushed.unwrap_or(n as u64);
        if buf.pushed < n as u64 {
            return Err(malformed(format!("{} pushes cannot fill {n} slots", buf.pushed)));
        }
        buf.episodes_ended = layout.episodes_ended;
        Ok(buf)
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::super::{Batch, RewardField, Transition};
    use super::*;

    /// A buffer that has wrapped, with interleaved open and closed streams.
    fn filled(capacity: usize, pushes: usize) -> ReplayBuffer {
        let mut buf = ReplayBuffer::new(capacity, 3, 2);
        for i in 0..pushes {
            let actor = (i % 3) as u32;
            let step = (i / 3) as u32 % 7;
            let episode = (i / 21) as u64;
            let x = i as f32;
            buf.push(Transition {
                actor,
                episode,
                step,
                obs: &[x, -x, 0.5],
                action: &[0.1 * x, 1.0],
                next_obs: &[x + 1.0, -x, 0.25],
                r_g: x.sin(),
                r_ub: x.cos(),
                env_reward: 2.0 * x,
                terminal: step == 6 && actor == 1,
            })
            .unwrap();
        }
        buf
    }

    fn sample(buf: &ReplayBuffer, seed: u64) -> Batch {
        let mut batch = Batch::default();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        buf.sample_into(&mut rng, 64, RewardField::Greedy, Some((6, 0.9)), &mut batch).unwrap();
        batch
    }

    #[test]
    fn a_saved_buffer_loads_and_samples_exactly_the_same_batches() {
        let dir = tempfile::tempdir().unwrap();
        for (capacity, pushes) in [(50, 20), (50, 137), (50, 0)] {
            let mut buf = filled(capacity, pushes);
            for _ in 0..pushes / 7 {
                buf.end_episode();
            }
            let path = dir.path().join("replay.safetensors");
            buf.save(&path).unwrap();
            let mut loaded = ReplayBuffer::load(&path, capacity, 3, 2).unwrap();
            assert_eq!((loaded.len(), loaded.cursor), (buf.len(), buf.cursor));
            // AdRIL's tags: the insertion index of every slot, and the episodes ended.
            assert_eq!((loaded.pushed(), loaded.episodes_ended()), (pushes as u64, (pushes / 7) as u64));
            for slot in 0..loaded.len() {
                // `filled` writes obs[0] = the insertion index.
                assert_eq!(loaded.insertion_index(slot) as f32, loaded.obs[slot * 3], "slot {slot}");
            }
            assert_eq!(loaded.last_slot, buf.last_slot);
            if pushes > 0 {
                let (a, b) = (sample(&buf, 4), sample(&loaded, 4));
                assert_eq!(a.obs_action, b.obs_action);
                assert_eq!(a.reward, b.reward);
                assert_eq!(a.lb_return, b.lb_return);
                assert_eq!(a.lb_obs, b.lb_obs);
            }
            // And it goes on as the original does: the next pushes link to the open streams.
            let mut original = buf.clone();
            for b in [&mut original, &mut loaded] {
                b.push(Transition {
                    actor: 0,
                    episode: (pushes / 21) as u64,
                    step: (pushes / 3) as u32 % 7,
                    obs: &[9.0, 9.0, 9.0],
                    action: &[0.0, 0.0],
                    next_obs: &[9.0, 9.0, 9.0],
                    r_g: 1.0,
                    r_ub: 1.0,
                    env_reward: 1.0,
                    terminal: false,
                })
                .unwrap();
            }
            assert_eq!(original.next_slot, loaded.next_slot);
            assert_eq!(original.last_slot, loaded.last_slot);
        }
    }

    #[test]
    fn a_torn_altered_or_mismatched_file_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("replay.safetensors");
        let buf = filled(40, 90);
        buf.save(&path).unwrap();
        let err = ReplayBuffer::load(&path, 41, 3, 2).unwrap_err();
        assert!(
            matches!(err, SnapshotError::Mismatch { .. }) && err.to_string().contains("capacity 40"),
            "{err}"
        );
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 10]).unwrap();
        let err = ReplayBuffer::load(&path, 40, 3, 2).unwrap_err();
        assert!(
            matches!(err, SnapshotError::Malformed { .. }) && err.to_string().contains("replay.safetensors"),
            "{err}"
        );
        let mut altered = bytes.clone();
        let last = altered.len() - 3;
        altered[last] ^= 0x40;
        std::fs::write(&path, &altered).unwrap();
        let err = ReplayBuffer::load(&path, 40, 3, 2).unwrap_err();
        assert!(err.to_string().contains("checksum"), "{err}");
        std::fs::write(&path, b"not a snapshot").unwrap();
        assert!(matches!(ReplayBuffer::load(&path, 40, 3, 2), Err(SnapshotError::Malformed { .. })));
    }
}
