//! A task's action box: per-dimension bounds `[low, high]`, and how a config states them.
//!
//! The policy's `tanh` output is mapped onto the box dimension by dimension
//! (`center + half_range * tanh`); exploration and target-smoothing noise scale with each
//! dimension's half range and are clamped to the box. A symmetric box `[-m, m]` has center 0 and
//! half range m exactly, so it computes what TD3's single `max_action` did, bit for bit.

use serde::{Deserialize, Serialize};

/// Why action bounds were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ActionBoundsError {
    #[error("action bounds have {low} lower and {high} upper values")]
    Lengths { low: usize, high: usize },
    #[error("action bounds have {got} dimensions, the actions have {expected}")]
    WrongDim { got: usize, expected: usize },
    #[error("action dimension {index}: [{low}, {high}] is not a finite interval with low < high")]
    Empty { index: usize, low: f32, high: f32 },
    #[error("a symmetric action bound must be finite and positive, got {0}")]
    Symmetric(f32),
}

/// A checked per-dimension box: finite bounds, `low < high` in every dimension.
#[derive(Debug, Clone, PartialEq)]
pub struct ActionBox {
    low: Vec<f32>,
    high: Vec<f32>,
}

impl ActionBox {
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Result<Self, ActionBoundsError> {
        if low.len() != high.len() || low.is_empty() {
            return Err(ActionBoundsError::Lengths { low: low.len(), high: high.len() });
        }
        for (index, (&l, &h)) in low.iter().zip(&high).enumerate() {
            // `h - l` finite too: the half range must not overflow.
            if !(l < h && (h - l).is_finite()) {
                return Err(ActionBoundsError::Empty { index, low: l, high: h });
            }
        }
        Ok(Self { low, high })
    }

    /// `[-bound, bound]` in each of `dim` dimensions.
    pub fn symmetric(bound: f32, dim: usize) -> Result<Self, ActionBoundsError> {
        if !(bound.is_finite() && bound > 0.0) {
            return Err(ActionBoundsError::Symmetric(bound));
        }
        Self::new(vec![-bound; dim], vec![bound; dim])
    }

    pub fn dim(&self) -> usize {
        self.low.len()
    }

    pub fn low(&self) -> &[f32] {
        &self.low
    }

    pub fn high(&self) -> &[f32] {
        &self.high
    }

    /// `(low + high) / 2` per dimension: exactly 0 for a symmetric box.
    pub fn center(&self) -> Vec<f32> {
        self.low.iter().zip(&self.high).map(|(l, h)| (l + h) * 0.5).collect()
    }

    /// `(high - low) / 2` per dimension: exactly m for `[-m, m]`.
    pub fn half_range(&self) -> Vec<f32> {
        self.low.iter().zip(&self.high).map(|(l, h)| (h - l) * 0.5).collect()
    }

    /// `value` clamped to dimension `index`'s bounds.
    pub fn clamp(&self, index: usize, value: f32) -> f32 {
        value.clamp(self.low[index], self.high[index])
    }
}

/// How a config states the action box: one symmetric bound for every dimension (TD3's
/// `max_action`, a number in TOML), or bounds per dimension (`{ low = [..], high = [..] }`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum ActionBounds {
    /// `[-m, m]` in every dimension.
    Symmetric(f32),
    /// `[low[i], high[i]]` in dimension i.
    PerDimension { low: Vec<f32>, high: Vec<f32> },
}

impl Default for ActionBounds {
    fn default() -> Self {
        ActionBounds::Symmetric(1.0)
    }
}

impl ActionBounds {
    /// A task's bounds as a config states them: `Symmetric(m)` when every dimension is `[-m, m]`
    /// with the same m (so the symmetric tasks' configs read as they did with `max_action`), else
    /// per dimension.
    pub fn of_task(low: &[f32], high: &[f32]) -> Self {
        match high.first() {
            Some(&m) if low.len() == high.len() && low.iter().zip(high).all(|(&l, &h)| h == m && l == -m) => {
                ActionBounds::Symmetric(m)
            }
            _ => ActionBounds::PerDimension { low: low.to_vec(), high: high.to_vec() },
        }
    }

    /// The checked box for actions of `dim` dimensions.
    pub fn to_box(&self, dim: usize) -> Result<ActionBox, ActionBoundsError> {
        match self {
            ActionBounds::Symmetric(m) => ActionBox::symmetric(*m, dim),
            ActionBounds::PerDimension { low, high } => {
                if low.len() != dim {
                    return Err(ActionBoundsError::WrongDim { got: low.len(), expected: dim });
                }
                ActionBox::new(low.clone(), high.clone())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symmetric_box_has_center_zero_and_half_range_m_exactly() {
        for m in [1.0f32, 0.4, 2.5, 1e-3, 3.3e37] {
            let b = ActionBox::symmetric(m, 3).unwrap();
            assert_eq!(b.center(), vec![0.0; 3]);
            assert_eq!(b.half_range(), vec![m; 3], "bound {m}");
            assert!(b.center().iter().all(|c| c.to_bits() == 0), "a center of +0.0, not -0.0");
        }
    }

    #[test]
    fn an_asymmetric_box_maps_its_center_and_half_range() {
        let b = ActionBox::new(vec![0.0, -3.0], vec![2.0, 1.0]).unwrap();
        assert_eq!((b.center(), b.half_range()), (vec![1.0, -1.0], vec![1.0, 2.0]));
        assert_eq!((b.clamp(0, -0.5), b.clamp(0, 2.5), b.clamp(1, -2.0)), (0.0, 2.0, -2.0));
    }

    #[test]
    fn bad_boxes_are_refused_naming_the_dimension() {
        assert_eq!(
            ActionBox::new(vec![0.0, 1.0], vec![2.0, 1.0]),
            Err(ActionBoundsError::Empty { index: 1, low: 1.0, high: 1.0 })
        );
        assert!(ActionBox::new(vec![f32::NAN], vec![1.0]).is_err());
        assert!(ActionBox::new(vec![-f32::MAX], vec![f32::MAX]).is_err(), "the half range overflows");
        assert!(matches!(ActionBox::new(vec![0.0], vec![]), Err(ActionBoundsError::Lengths { .. })));
        assert_eq!(ActionBox::symmetric(0.0, 2), Err(ActionBoundsError::Symmetric(0.0)));
        let per = ActionBounds::PerDimension { low: vec![0.0], high: vec![1.0] };
        assert_eq!(per.to_box(2), Err(ActionBoundsError::WrongDim { got: 1, expected: 2 }));
    }

    #[test]
    fn a_task_states_its_bounds_symmetric_when_it_can() {
        assert_eq!(ActionBounds::of_task(&[-1.0; 3], &[1.0; 3]), ActionBounds::Symmetric(1.0));
        assert_eq!(
            ActionBounds::of_task(&[-1.0, -2.0], &[1.0, 2.0]),
            ActionBounds::PerDimension { low: vec![-1.0, -2.0], high: vec![1.0, 2.0] },
            "one bound per dimension: no single m"
        );
        assert_eq!(
            ActionBounds::of_task(&[0.0], &[2.0]),
            ActionBounds::PerDimension { low: vec![0.0], high: vec![2.0] }
        );
    }

    #[test]
    fn configs_state_bounds_as_a_number_or_per_dimension() {
        #[derive(Deserialize, Serialize, Debug, PartialEq)]
        struct C {
            bounds: ActionBounds,
        }
        let symmetric: C = toml::from_str("bounds = 2.0").unwrap();
        assert_eq!(symmetric.bounds, ActionBounds::Symmetric(2.0));
        let integer: C = toml::from_str("bounds = 1").unwrap();
        assert_eq!(integer.bounds, ActionBounds::Symmetric(1.0));
        let per: C = toml::from_str("bounds = { low = [0.0, -3.0], high = [2.0, 1.0] }").unwrap();
        assert_eq!(per.bounds, ActionBounds::PerDimension { low: vec![0.0, -3.0], high: vec![2.0, 1.0] });
        assert_eq!(toml::from_str::<C>(&toml::to_string(&per).unwrap()).unwrap(), per);
    }
}
