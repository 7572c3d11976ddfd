//! Demonstrations file format (NPZ), shared by every part of cemd.
//!
//! One `.npz` archive (what `numpy.savez` writes and `numpy.load` reads) with
//!
//! | array | shape | dtype |
//! |---|---|---|
//! | `observations` | `[T, obs_dim]` | float32 (float64 accepted on read) |
//! | `actions` | `[T, act_dim]` | float32 (float64 accepted on read) |
//! | `episode_ends` | `[E]` | int64 (int32 accepted on read): exclusive cumulative end of each episode |
//! | `rewards` (optional) | `[T]` | float32 (float64 accepted on read) |
//!
//! Values are held as `f32` ([`Demonstrations`], what every process exchanges) or, for exact offline
//! scoring of float64 files, as `f64` ([`Demonstrations::read_npz_f64`]).
//!
//! Episode `i` covers steps `episode_ends[i-1]..episode_ends[i]` (the first starts at 0). Every
//! episode is non-empty, `episode_ends` is strictly increasing and its last entry is `T`, and no value
//! is NaN or infinite: [`Demonstrations::new`] and [`Demonstrations::read_npz`] refuse anything else
//! with a [`DemosError`] that names the file and the problem.

use std::io;
use std::ops::Range;
use std::path::Path;

use npyz::npz::{NpzArchive, NpzWriter};
use npyz::{Deserialize, NpyFile, Order, WriterBuilder};

/// A value type the demonstrations can be held in: `f32` (the default) or `f64`.
pub trait Scalar:
    Copy + PartialEq + std::fmt::Debug + Into<f64> + Deserialize + npyz::AutoSerialize + 'static
{
    /// Converts (rounding to nearest for `f32`).
    fn from_f64(v: f64) -> Self;
}

impl Scalar for f32 {
    fn from_f64(v: f64) -> Self {
        v as f32
    }
}

impl Scalar for f64 {
    fn from_f64(v: f64) -> Self {
        v
    }
}

/// Source name used in errors for demonstrations built in memory.
const IN_MEMORY: &str = "<in memory>";

/// A set of demonstration episodes, stored step-major (row `t` of each array is step `t`), with values
/// of type `T` (`f32` unless asked otherwise).
#[derive(Debug, Clone, PartialEq)]
pub struct Demonstrations<T: Scalar = f32> {
    /// Length of one observation.
    pub obs_dim: usize,
    /// Length of one action (0 allowed: observation-only data).
    pub act_dim: usize,
    /// Row-major `T x obs_dim`.
    pub observations: Vec<T>,
    /// Row-major `T x act_dim`.
    pub actions: Vec<T>,
    /// Exclusive cumulative end index of each episode; strictly increasing, last entry `T`.
    pub episode_ends: Vec<usize>,
    /// Optional per-step environment reward, length `T`.
    pub rewards: Option<Vec<T>>,
}

/// A refused or unreadable demonstrations file: which file (or `<in memory>`) and what was wrong.
#[derive(Debug, thiserror::Error)]
#[error("demonstrations {source_name}: {problem}")]
pub struct DemosError {
    /// The file path, or `<in memory>` for [`Demonstrations::new`].
    pub source_name: String,
    /// What was wrong.
    pub problem: DemosProblem,
}

/// What was wrong with a demonstrations file or in-memory set.
#[derive(Debug, thiserror::Error)]
pub enum DemosProblem {
    #[error("cannot read or write the archive: {0}")]
    Io(io::Error),
    #[error("missing array `{0}`")]
    MissingKey(&'static str),
    #[error("array `{key}` has shape {shape:?} (rank {}), expected rank {expected}", shape.len())]
    WrongRank { key: &'static str, shape: Vec<u64>, expected: usize },
    #[error("array `{key}` has dtype `{dtype}`, expected {expected}")]
    WrongDtype { key: &'static str, dtype: String, expected: &'static str },
    #[error("length mismatch: {0}")]
    LengthMismatch(String),
    #[error("bad `episode_ends`: {0}")]
    EpisodeEnds(String),
    #[error("episode {index} is empty (it ends where the previous one ends, at step {end})")]
    EmptyEpisode { index: usize, end: usize },
    #[error("array `{key}` holds a non-finite value ({value}) at step {step}")]
    NonFinite { key: &'static str, step: usize, value: f64 },
    #[error("array `{key}` has an NPY header that is not a plain array's: {reason}")]
    BadHeader { key: &'static str, reason: String },
}

impl DemosError {
    fn new(source_name: impl Into<String>, problem: DemosProblem) -> Self {
        Self { source_name: source_name.into(), problem }
    }
}

impl Demonstrations<f32> {
    /// Reads and validates an NPZ file (float64 arrays are rounded to f32).
    pub fn read_npz(path: impl AsRef<Path>) -> Result<Self, DemosError> {
        Self::read_npz_as(path)
    }
}

impl Demonstrations<f64> {
    /// Reads and validates an NPZ file keeping f64 precision (float32 arrays convert exactly).
    pub fn read_npz_f64(path: impl AsRef<Path>) -> Result<Self, DemosError> {
        Self::read_npz_as(path)
    }
}

impl<T: Scalar> Demonstrations<T> {
    /// Builds a validated set from row-major arrays; see the module docs for the rules.
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        observations: Vec<T>,
        actions: Vec<T>,
        episode_ends: Vec<usize>,
        rewards: Option<Vec<T>>,
    ) -> Result<Self, DemosError> {
        let demos = Self { obs_dim, act_dim, observations, actions, episode_ends, rewards };
        demos.validate().map_err(|problem| DemosError::new(IN_MEMORY, problem))?;
        Ok(demos)
    }

    /// Total number of steps `T` over all episodes.
    pub fn num_steps(&self) -> usize {
        self.episode_ends.last().copied().unwrap_or(0)
    }

    /// Number of episodes `E`.
    pub fn num_episodes(&self) -> usize {
        self.episode_ends.len()
    }

    /// Step range of episode `index` (panics if `index >= num_episodes()`, like slice indexing).
    pub fn episode_range(&self, index: usize) -> Range<usize> {
        let start = if index == 0 { 0 } else { self.episode_ends[index - 1] };
        start..self.episode_ends[index]
    }

    /// Observation of step `t` (length `obs_dim`).
    pub fn observation(&self, t: usize) -> &[T] {
        &self.observations[t * self.obs_dim..(t + 1) * self.obs_dim]
    }

    /// Action of step `t` (length `act_dim`).
    pub fn action(&self, t: usize) -> &[T] {
        &self.actions[t * self.act_dim..(t + 1) * self.act_dim]
    }

    /// Checks every rule of the format.
    fn validate(&self) -> Result<(), DemosProblem> {
        if self.obs_dim == 0 {
            return Err(DemosProblem::LengthMismatch("obs_dim is 0".into()));
        }
        if !self.observations.len().is_multiple_of(self.obs_dim) {
            return Err(DemosProblem::LengthMismatch(format!(
                "observations hold {} values, not a multiple of obs_dim {}",
                self.observations.len(),
                self.obs_dim
            )));
        }
        let steps = self.observations.len() / self.obs_dim;
        if self.actions.len() != steps * self.act_dim {
            return Err(DemosProblem::LengthMismatch(format!(
                "observations have {steps} steps but actions hold {} values (expected {steps} x {})",
                self.actions.len(),
                self.act_dim
            )));
        }
        if let Some(rewards) = &self.rewards {
            if rewards.len() != steps {
                return Err(DemosProblem::LengthMismatch(format!(
                    "observations have {steps} steps but rewards have {}",
                    rewards.len()
                )));
            }
        }
        validate_episode_ends(&self.episode_ends, steps)?;
        check_finite("observations", &self.observations, self.obs_dim)?;
        check_finite("actions", &self.actions, self.act_dim)?;
        if let Some(rewards) = &self.rewards {
            check_finite("rewards", rewards, 1)?;
        }
        Ok(())
    }

    /// Reads and validates an NPZ file into values of type `T`.
    pub fn read_npz_as(path: impl AsRef<Path>) -> Result<Self, DemosError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let file =
            std::fs::File::open(path).map_err(|e| DemosError::new(name.clone(), DemosProblem::Io(e)))?;
        Self::read_npz_from(io::BufReader::new(file), &name)
    }

    /// Reads and validates an NPZ archive from `reader` (bytes in memory, a file); `source_name`
    /// names it in errors.
    pub fn read_npz_from<R: io::Read + io::Seek>(reader: R, source_name: &str) -> Result<Self, DemosError> {
        let name = source_name.to_string();
        let fail = |problem| DemosError::new(name.clone(), problem);
        let mut archive = NpzArchive::new(reader).map_err(|e| fail(DemosProblem::Io(e)))?;

        let (obs_shape, observations) = read_floats(&mut archive, "observations", 2).map_err(fail)?;
        let (act_shape, actions) = read_floats(&mut archive, "actions", 2).map_err(fail)?;
        let (_, ends) = read_ints(&mut archive, "episode_ends").map_err(fail)?;
        let rewards = match read_floats(&mut archive, "rewards", 1) {
            Ok((_, rewards)) => Some(rewards),
            Err(DemosProblem::MissingKey(_)) => None,
            Err(problem) => return Err(fail(problem)),
        };

        let steps = obs_shape[0];
        if act_shape[0] != steps {
            return Err(fail(DemosProblem::LengthMismatch(format!(
                "observations have {steps} steps but actions have {}",
                act_shape[0]
            ))));
        }
        let obs_dim = to_usize(obs_shape[1]).map_err(fail)?;
        let act_dim = to_usize(act_shape[1]).map_err(fail)?;
        let mut episode_ends = Vec::with_capacity(ends.len());
        for (i, &end) in ends.iter().enumerate() {
            let end = usize::try_from(end)
                .map_err(|_| fail(DemosProblem::EpisodeEnds(format!("entry {i} is negative ({end})"))))?;
            episode_ends.push(end);
        }
        let demos = Self { obs_dim, act_dim, observations, actions, episode_ends, rewards };
        demos.validate().map_err(fail)?;
        Ok(demos)
    }

    /// Writes the set as an NPZ archive (arrays of `T`: float32 for the default; int64 `episode_ends`).
    pub fn write_npz(&self, path: impl AsRef<Path>) -> Result<(), DemosError> {
        let path = path.as_ref();
        let fail = |e: io::Error| DemosError::new(path.display().to_string(), DemosProblem::Io(e));
        self.validate().map_err(|problem| DemosError::new(path.display().to_string(), problem))?;
        let steps = self.num_steps() as u64;
        let mut npz = NpzWriter::create(path).map_err(fail)?;
        write_array(&mut npz, "observations", &[steps, self.obs_dim as u64], &self.observations)
            .map_err(fail)?;
        write_array(&mut npz, "actions", &[steps, self.act_dim as u64], &self.actions).map_err(fail)?;
        let ends: Vec<i64> = self.episode_ends.iter().map(|&e| e as i64).collect();
        write_array(&mut npz, "episode_ends", &[ends.len() as u64], &ends).map_err(fail)?;
        if let Some(rewards) = &self.rewards {
            write_array(&mut npz, "rewards", &[steps], rewards).map_err(fail)?;
        }
        npz.zip_writer().finish().map_err(|e| fail(io::Error::other(e)))?;
        Ok(())
    }
}

fn validate_episode_ends(ends: &[usize], steps: usize) -> Result<(), DemosProblem> {
    let Some(&last) = ends.last() else {
        return Err(DemosProblem::EpisodeEnds("no episodes (the array is empty)".into()));
    };
    let mut previous = 0;
    for (index, &end) in ends.iter().enumerate() {
        if end < previous {
            return Err(DemosProblem::EpisodeEnds(format!(
                "not increasing: entry {index} is {end} after {previous}"
            )));
        }
        if end == previous {
            return Err(DemosProblem::EmptyEpisode { index, end });
        }
        previous = end;
    }
    if last != steps {
        return Err(DemosProblem::EpisodeEnds(format!(
            "last entry is {last}, expected the step count {steps}"
        )));
    }
    Ok(())
}

fn check_finite<T: Scalar>(key: &'static str, values: &[T], row_len: usize) -> Result<(), DemosProblem> {
    match values.iter().position(|&v| !v.into().is_finite()) {
        None => Ok(()),
        Some(i) => Err(DemosProblem::NonFinite { key, step: i / row_len.max(1), value: values[i].into() }),
    }
}

fn to_usize(v: u64) -> Result<usize, DemosProblem> {
    usize::try_from(v).map_err(|_| DemosProblem::LengthMismatch(format!("dimension {v} too large")))
}

/// numpy's own bound on an NPY header (`max_header_size` of `np.load`); ours take about 128.
const MAX_HEADER_BYTES: usize = 10_000;
/// A plain array's header nests brackets 2 deep: the dict `{...}` and its shape tuple `(...)`.
const MAX_HEADER_NESTING: usize = 2;

/// Refuses an NPY header a plain float or int array would not have, before `npyz` parses it: its
/// Python-literal parser backtracks exponentially in the nesting of `{` (a dict or a set at each
/// level), so a crafted header of a few hundred bytes can spin it for minutes, and a version-2
/// header's 32-bit length would be allocated whole.
fn check_header<R: io::Read + io::Seek>(
    archive: &mut NpzArchive<R>,
    key: &'static str,
) -> Result<(), DemosProblem> {
    let bad = |reason: String| DemosProblem::BadHeader { key, reason };
    let entry = match archive.zip_archive().by_name(&format!("{key}.npy")) {
        Ok(entry) => entry,
        // Missing or unreadable entries get `npyz`'s own answer in `open_array`.
        Err(_) => return Ok(()),
    };
    let mut entry = io::Read::take(entry, (12 + MAX_HEADER_BYTES) as u64);
    let mut pre = [0u8; 8];
    if io::Read::read_exact(&mut entry, &mut pre).is_err() || &pre[..6] != b"\x93NUMPY" {
        return Err(bad("no NPY magic at its start".into()));
    }
    let length = match pre[6] {
        1 => {
            let mut n = [0u8; 2];
            io::Read::read_exact(&mut entry, &mut n).map_err(|e| bad(format!("truncated: {e}")))?;
            u16::from_le_bytes(n) as usize
        }
        2 | 3 => {
            let mut n = [0u8; 4];
            io::Read::read_exact(&mut entry, &mut n).map_err(|e| bad(format!("truncated: {e}")))?;
            u32::from_le_bytes(n) as usize
        }
        v => return Err(bad(format!("NPY format version {v}.{} (1, 2 and 3 exist)", pre[7]))),
    };
    if length > MAX_HEADER_BYTES {
        return Err(bad(format!("{length} bytes long (at most {MAX_HEADER_BYTES})")));
    }
    let mut text = vec![0u8; length];
    io::Read::read_exact(&mut entry, &mut text).map_err(|e| bad(format!("truncated: {e}")))?;
    let (mut depth, mut deepest) = (0usize, 0usize);
    for &byte in &text {
        match byte {
            b'{' | b'[' | b'(' => {
                depth += 1;
                deepest = deepest.max(depth);
            }
            b'}' | b']' | b')' => depth = depth.saturating_sub(1),
            _ => {}
        }
    }
    if deepest > MAX_HEADER_NESTING {
        return Err(bad(format!(
            "brackets nest {deepest} deep (a plain array's header nests {MAX_HEADER_NESTING}: the dict and its shape)"
        )));
    }
    Ok(())
}

/// Opens array `key` and checks its header and rank.
fn open_array<'a, R: io::Read + io::Seek>(
    archive: &'a mut NpzArchive<R>,
    key: &'static str,
    rank: usize,
) -> Result<NpyFile<impl io::Read + 'a>, DemosProblem> {
    check_header(archive, key)?;
    let array = archive.by_name(key).map_err(DemosProblem::Io)?.ok_or(DemosProblem::MissingKey(key))?;
    if array.shape().len() != rank {
        return Err(DemosProblem::WrongRank { key, shape: array.shape().to_vec(), expected: rank });
    }
    // The reader counts `product(shape)` values, wrapping where the product overflows: a header
    // whose product does not fit would read fewer values than its shape says.
    let fits =
        array.shape().iter().try_fold(1u64, |n, &d| n.checked_mul(d)).and_then(|n| usize::try_from(n).ok());
    if fits.is_none_or(|n| n.checked_mul(8).is_none()) {
        return Err(DemosProblem::LengthMismatch(format!(
            "array `{key}` has shape {:?}, whose size does not fit in memory",
            array.shape()
        )));
    }
    Ok(array)
}

/// Reads a C-order vector of `T` from `array`, transposing a Fortran-order matrix.
fn read_as<T: Deserialize + Copy, R: io::Read>(
    array: NpyFile<R>,
) -> Result<Result<Vec<T>, NpyFile<R>>, DemosProblem> {
    let shape = array.shape().to_vec();
    let order = array.order();
    let reader = match array.try_data::<T>() {
        Ok(reader) => reader,
        Err(array) => return Ok(Err(array)),
    };
    let values: Vec<T> = reader.collect::<io::Result<_>>().map_err(DemosProblem::Io)?;
    if order == Order::Fortran && shape.len() == 2 {
        let (rows, cols) = (shape[0] as usize, shape[1] as usize);
        if rows.checked_mul(cols) != Some(values.len()) {
            return Err(DemosProblem::LengthMismatch(format!(
                "a {rows} x {cols} array holds {} values",
                values.len()
            )));
        }
        let mut c_order = Vec::with_capacity(values.len());
        for r in 0..rows {
            c_order.extend((0..cols).map(|c| values[c * rows + r]));
        }
        return Ok(Ok(c_order));
    }
    Ok(Ok(values))
}

fn read_floats<T: Scalar, R: io::Read + io::Seek>(
    archive: &mut NpzArchive<R>,
    key: &'static str,
    rank: usize,
) -> Result<(Vec<u64>, Vec<T>), DemosProblem> {
    const EXPECTED: &str = "float32 or float64";
    let array = open_array(archive, key, rank)?;
    let shape = array.shape().to_vec();
    let array = match read_as::<f32, _>(array)? {
        Ok(values) => return Ok((shape, values.into_iter().map(|v| T::from_f64(v.into())).collect())),
        Err(array) => array,
    };
    let dtype = array.dtype().descr();
    match read_as::<f64, _>(array)? {
        Ok(values) => Ok((shape, values.into_iter().map(T::from_f64).collect())),
        Err(_) => Err(DemosProblem::WrongDtype { key, dtype, expected: EXPECTED }),
    }
}

fn read_ints<R: io::Read + io::Seek>(
    archive: &mut NpzArchive<R>,
    key: &'static str,
) -> Result<(Vec<u64>, Vec<i64>), DemosProblem> {
    const EXPECTED: &str = "int64 or int32";
    let array = open_array(archive, key, 1)?;
    let shape = array.shape().to_vec();
    let array = match read_as::<i64, _>(array)? {
        Ok(values) => return Ok((shape, values)),
        Err(array) => array,
    };
    let dtype = array.dtype().descr();
    match read_as::<i32, _>(array)? {
        Ok(values) => Ok((shape, values.into_iter().map(i64::from).collect())),
        Err(_) => Err(DemosProblem::WrongDtype { key, dtype, expected: EXPECTED }),
    }
}

fn write_array<T: npyz::AutoSerialize + Copy, W: io::Write + io::Seek>(
    npz: &mut NpzWriter<W>,
    name: &str,
    shape: &[u64],
    values: &[T],
) -> io::Result<()> {
    let mut writer = npz.array::<T>(name, Default::default())?.default_dtype().shape(shape).begin_nd()?;
    writer.extend(values.iter().copied())?;
    writer.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Demonstrations {
        // Two episodes: 3 steps and 2 steps, obs_dim 2, act_dim 1.
        Demonstrations::new(
            2,
            1,
            vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
            vec![0.5, 1.5, 2.5, 3.5, 4.5],
            vec![3, 5],
            Some(vec![1.0, 1.0, 0.0, 2.0, 2.0]),
        )
        .unwrap()
    }

    #[test]
    fn accessors() {
        let d = sample();
        assert_eq!(d.num_steps(), 5);
        assert_eq!(d.num_episodes(), 2);
        assert_eq!(d.episode_range(0), 0..3);
        assert_eq!(d.episode_range(1), 3..5);
        assert_eq!(d.observation(4), &[8.0, 9.0]);
        assert_eq!(d.action(3), &[3.5]);
    }

    #[test]
    fn round_trip_with_and_without_rewards() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.npz");
        let d = sample();
        d.write_npz(&path).unwrap();
        assert_eq!(Demonstrations::read_npz(&path).unwrap(), d);
        let mut no_rewards = d.clone();
        no_rewards.rewards = None;
        no_rewards.write_npz(&path).unwrap();
        assert_eq!(Demonstrations::read_npz(&path).unwrap(), no_rewards);
    }

    /// Writes an archive with arbitrary arrays, so that refusals can be tested.
    enum Arr {
        F32(Vec<u64>, Vec<f32>),
        F64(Vec<u64>, Vec<f64>),
        I64(Vec<u64>, Vec<i64>),
        U8(Vec<u64>, Vec<u8>),
    }

    fn write_raw(path: &Path, arrays: &[(&str, Arr)]) {
        let mut npz = NpzWriter::create(path).unwrap();
        for (name, arr) in arrays {
            match arr {
                Arr::F32(s, v) => write_array(&mut npz, name, s, v).unwrap(),
                Arr::F64(s, v) => write_array(&mut npz, name, s, v).unwrap(),
                Arr::I64(s, v) => write_array(&mut npz, name, s, v).unwrap(),
                Arr::U8(s, v) => write_array(&mut npz, name, s, v).unwrap(),
            }
        }
        npz.zip_writer().finish().unwrap();
    }

    fn good_arrays() -> Vec<(&'static str, Arr)> {
        vec![
            ("observations", Arr::F32(vec![3, 2], vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0])),
            ("actions", Arr::F32(vec![3, 1], vec![0.1, 0.2, 0.3])),
            ("episode_ends", Arr::I64(vec![2], vec![1, 3])),
        ]
    }

    fn refusal(edit: impl FnOnce(&mut Vec<(&'static str, Arr)>)) -> DemosError {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.npz");
        let mut arrays = good_arrays();
        edit(&mut arrays);
        write_raw(&path, &arrays);
        let err = Demonstrations::read_npz(&path).unwrap_err();
        assert!(err.to_string().contains("bad.npz"), "error does not name the file: {err}");
        err
    }

    fn set(arrays: &mut [(&'static str, Arr)], key: &str, arr: Arr) {
        arrays.iter_mut().find(|(k, _)| *k == key).unwrap().1 = arr;
    }

    #[test]
    fn good_raw_file_reads_and_float64_is_accepted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ok.npz");
        let mut arrays = good_arrays();
        set(&mut arrays, "actions", Arr::F64(vec![3, 1], vec![0.1, 0.2, 0.3]));
        arrays.push(("rewards", Arr::F64(vec![3], vec![1.0, 2.0, 3.0])));
        write_raw(&path, &arrays);
        let d = Demonstrations::read_npz(&path).unwrap();
        assert_eq!(d.actions, vec![0.1f32, 0.2, 0.3]);
        assert_eq!(d.rewards, Some(vec![1.0, 2.0, 3.0]));
        assert_eq!(d.episode_ends, vec![1, 3]);
    }

    #[test]
    fn read_npz_f64_keeps_float64_precision() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f64.npz");
        let mut arrays = good_arrays();
        let precise = 1.0 + 1e-12;
        set(&mut arrays, "observations", Arr::F64(vec![3, 2], vec![precise, 1.0, 2.0, 3.0, 4.0, 5.0]));
        write_raw(&path, &arrays);
        let exact = Demonstrations::read_npz_f64(&path).unwrap();
        assert_eq!(exact.observations[0], precise);
        assert_eq!(exact.actions, vec![f64::from(0.1f32), f64::from(0.2f32), f64::from(0.3f32)]);
        let rounded: Demonstrations = Demonstrations::read_npz(&path).unwrap();
        assert_eq!(rounded.observations[0], 1.0f32);
        let err = Demonstrations::<f64>::new(1, 0, vec![f64::NAN], vec![], vec![1], None).unwrap_err();
        assert!(matches!(err.problem, DemosProblem::NonFinite { .. }));
    }

    #[test]
    fn missing_file_is_refused() {
        let err = Demonstrations::read_npz("/nonexistent/demos.npz").unwrap_err();
        assert!(matches!(err.problem, DemosProblem::Io(_)));
        assert!(err.to_string().contains("/nonexistent/demos.npz"));
    }

    #[test]
    fn missing_keys_are_refused() {
        for key in ["observations", "actions", "episode_ends"] {
            let err = refusal(|a| a.retain(|(k, _)| *k != key));
            assert!(matches!(err.problem, DemosProblem::MissingKey(k) if k == key), "{err}");
        }
    }

    #[test]
    fn wrong_rank_is_refused() {
        let err = refusal(|a| set(a, "observations", Arr::F32(vec![6], vec![0.0; 6])));
        assert!(matches!(err.problem, DemosProblem::WrongRank { key: "observations", expected: 2, .. }));
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![1, 2], vec![1, 3])));
        assert!(matches!(err.problem, DemosProblem::WrongRank { key: "episode_ends", .. }));
        let err = refusal(|a| a.push(("rewards", Arr::F32(vec![3, 1], vec![0.0; 3]))));
        assert!(matches!(err.problem, DemosProblem::WrongRank { key: "rewards", .. }));
    }

    #[test]
    fn wrong_dtype_is_refused() {
        let err = refusal(|a| set(a, "observations", Arr::U8(vec![3, 2], vec![0; 6])));
        assert!(matches!(err.problem, DemosProblem::WrongDtype { key: "observations", .. }), "{err}");
        let err = refusal(|a| set(a, "episode_ends", Arr::F32(vec![2], vec![1.0, 3.0])));
        assert!(matches!(err.problem, DemosProblem::WrongDtype { key: "episode_ends", .. }), "{err}");
    }

    #[test]
    fn length_mismatch_is_refused() {
        let err = refusal(|a| set(a, "actions", Arr::F32(vec![2, 1], vec![0.0; 2])));
        assert!(matches!(err.problem, DemosProblem::LengthMismatch(_)), "{err}");
        let err = refusal(|a| a.push(("rewards", Arr::F32(vec![4], vec![0.0; 4]))));
        assert!(matches!(err.problem, DemosProblem::LengthMismatch(_)), "{err}");
    }

    #[test]
    fn bad_episode_ends_are_refused() {
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![2], vec![2, 1])));
        assert!(matches!(err.problem, DemosProblem::EpisodeEnds(_)), "{err}");
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![2], vec![1, 2])));
        assert!(err.to_string().contains("expected the step count 3"), "{err}");
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![2], vec![1, 4])));
        assert!(matches!(err.problem, DemosProblem::EpisodeEnds(_)), "{err}");
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![0], vec![])));
        assert!(matches!(err.problem, DemosProblem::EpisodeEnds(_)), "{err}");
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![2], vec![-1, 3])));
        assert!(matches!(err.problem, DemosProblem::EpisodeEnds(_)), "{err}");
    }

    #[test]
    fn empty_episodes_are_refused() {
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![3], vec![1, 1, 3])));
        assert!(matches!(err.problem, DemosProblem::EmptyEpisode { index: 1, end: 1 }), "{err}");
        let err = refusal(|a| set(a, "episode_ends", Arr::I64(vec![2], vec![0, 3])));
        assert!(matches!(err.problem, DemosProblem::EmptyEpisode { index: 0, .. }), "{err}");
    }

    #[test]
    fn non_finite_values_are_refused() {
        let err = refusal(|a| {
            set(a, "observations", Arr::F32(vec![3, 2], vec![0.0, 1.0, 2.0, f32::NAN, 4.0, 5.0]))
        });
        assert!(matches!(err.problem, DemosProblem::NonFinite { key: "observations", step: 1, .. }), "{err}");
        let err = refusal(|a| set(a, "actions", Arr::F64(vec![3, 1], vec![0.0, 0.0, f64::INFINITY])));
        assert!(matches!(err.problem, DemosProblem::NonFinite { key: "actions", step: 2, .. }), "{err}");
        let err = refusal(|a| a.push(("rewards", Arr::F32(vec![3], vec![0.0, f32::NEG_INFINITY, 0.0]))));
        assert!(matches!(err.problem, DemosProblem::NonFinite { key: "rewards", step: 1, .. }), "{err}");
    }

    #[test]
    fn constructor_refuses_bad_input() {
        let err = Demonstrations::new(2, 1, vec![0.0; 4], vec![0.0; 3], vec![2], None).unwrap_err();
        assert!(matches!(err.problem, DemosProblem::LengthMismatch(_)));
        assert!(err.to_string().contains(IN_MEMORY));
        let err = Demonstrations::new(1, 1, vec![0.0; 2], vec![0.0; 2], vec![1, 1, 2], None).unwrap_err();
        assert!(matches!(err.problem, DemosProblem::EmptyEpisode { .. }));
        let err = Demonstrations::new(1, 0, vec![f32::NAN], vec![], vec![1], None).unwrap_err();
        assert!(matches!(err.problem, DemosProblem::NonFinite { .. }));
    }

    use crate::fuzzing::{npy_member as npy, npz_archive as npz};

    fn f32_bytes(values: &[f32]) -> Vec<u8> {
        values.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// `episode_ends` of one 3-step episode.
    fn ends_of_one_3_step_episode() -> Vec<u8> {
        npy("{'descr': '<i8', 'fortran_order': False, 'shape': (1,), }", &3i64.to_le_bytes())
    }

    #[test]
    fn fortran_arrays_are_transposed_and_shapes_that_overflow_refused() {
        let fortran = |shape: &str, data: &[u8]| {
            npy(&format!("{{'descr': '<f4', 'fortran_order': True, 'shape': {shape}, }}"), data)
        };
        let ends = ends_of_one_3_step_episode();
        // Column-major [3, 2]: the columns are (0, 2, 4) and (1, 3, 5).
        let good = npz(&[
            ("observations", fortran("(3, 2)", &f32_bytes(&[0.0, 2.0, 4.0, 1.0, 3.0, 5.0]))),
            ("actions", fortran("(3, 1)", &f32_bytes(&[7.0, 8.0, 9.0]))),
            ("episode_ends", ends.clone()),
        ]);
        let demos = Demonstrations::<f32>::read_npz_from(io::Cursor::new(good), "good").unwrap();
        assert_eq!(demos.observations, vec![0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(demos.actions, vec![7.0, 8.0, 9.0]);
        // 2^32 x 2^32 values wrap to 0 in the reader's count: refused, not transposed out of bounds.
        for shape in ["(4294967296, 4294967296)", "(2, 9223372036854775808)", "(3, 6148914691236517206)"] {
            let bad = npz(&[
                ("observations", fortran(shape, &[])),
                ("actions", fortran("(3, 1)", &f32_bytes(&[7.0, 8.0, 9.0]))),
                ("episode_ends", ends.clone()),
            ]);
            let err = Demonstrations::<f32>::read_npz_from(io::Cursor::new(bad), "bad").unwrap_err();
            assert!(matches!(err.problem, DemosProblem::LengthMismatch(_)), "{shape}: {err}");
        }
    }

    /// The fuzzer's hang (issue 15): `{` nested deep makes the header parser try a dict and a set
    /// at every level. Such headers, and overlong ones, are refused before that parser runs.
    #[test]
    fn headers_no_plain_array_has_are_refused() {
        let plain = |shape: &str, data: &[u8]| {
            npy(&format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape}, }}"), data)
        };
        let ends = ends_of_one_3_step_episode();
        let archive = |observations: Vec<u8>| {
            npz(&[
                ("observations", observations),
                ("actions", plain("(3, 1)", &f32_bytes(&[7.0, 8.0, 9.0]))),
                ("episode_ends", ends.clone()),
            ])
        };
        let read = |bytes: Vec<u8>| Demonstrations::<f32>::read_npz_from(io::Cursor::new(bytes), "crafted");
        // The plain header passes the check and reads.
        assert!(read(archive(plain("(3, 2)", &f32_bytes(&[0.0; 6])))).is_ok());

        let deep = format!("{}1{}", "{".repeat(40), "}".repeat(40));
        let long = format!(
            "{{'descr': '<f4', 'fortran_order': False, 'shape': (3, 2), 'x': '{}'}}",
            "a".repeat(20_000)
        );
        let mut version2 = b"\x93NUMPY\x02\x00".to_vec();
        version2.extend(u32::MAX.to_le_bytes());
        let mut version9 = plain("(3, 2)", &f32_bytes(&[0.0; 6]));
        version9[6] = 9;
        for (what, bytes) in [
            ("nested", npy(&deep, &[])),
            (
                "structured dtype",
                npy("{'descr': [('a', '<f4')], 'fortran_order': False, 'shape': (3,), }", &[]),
            ),
            ("long", npy(&long, &[])),
            ("4 GiB length", version2),
            ("version 9", version9),
            ("no magic", b"PK not an npy".to_vec()),
        ] {
            let err = read(archive(bytes)).unwrap_err();
            assert!(
                matches!(err.problem, DemosProblem::BadHeader { key: "observations", .. }),
                "{what}: {err}"
            );
        }
    }
}
