//! Fused CPU kernels as candle custom ops: bias + activation, activation gradients, and the in-place
//! optimiser updates (Adam, Polyak averaging).
//!
//! Candle's generic element-wise ops walk strided layouts and allocate once per op; a TD3 update runs
//! dozens of them, so the few that matter are written here once, over contiguous f32 slices.

use std::cell::RefCell;

use candle_core::{CpuStorage, InplaceOp2, Layout, Tensor};
use cemd_proto::action_bounds::ActionBox;

/// The contiguous f32 values of a tensor operand.
fn f32_slice<'a>(storage: &'a CpuStorage, layout: &Layout, op: &str) -> candle_core::Result<&'a [f32]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: operand must be contiguous")))?;
    Ok(&storage.as_slice::<f32>()?[start..end])
}

fn f32_slice_mut<'a>(
    storage: &'a mut CpuStorage,
    layout: &Layout,
    op: &str,
) -> candle_core::Result<&'a mut [f32]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{op}: operand must be contiguous")))?;
    match storage {
        CpuStorage::F32(v) => Ok(&mut v[start..end]),
        _ => Err(candle_core::Error::Msg(format!("{op}: expected f32 storage"))),
    }
}

/// The activation that follows a dense layer.
#[derive(Debug, Clone, PartialEq)]
pub enum Activation {
    Relu,
    Identity,
    /// `tanh(z)` by [`fast_tanh`]: the DAC discriminator's hidden layers.
    Tanh,
    /// `tanh(z) * scale + center` per output dimension: TD3's bounded action head, onto the task's
    /// action box (`scale` its half ranges, `center` its centers; see [`Activation::tanh_onto`]).
    TanhBox {
        scale: Vec<f32>,
        center: Vec<f32>,
    },
}

impl Activation {
    /// The action head whose outputs span `bounds`. For a symmetric box `[-m, m]` it is
    /// `tanh(z) * m + 0`: TD3's `max_action * tanh(z)`.
    pub fn tanh_onto(bounds: &ActionBox) -> Self {
        Activation::TanhBox { scale: bounds.half_range(), center: bounds.center() }
    }
}

/// `z <- act(z + b)` in place, where `z` is `[G, N, out]` and `b` is `[G, 1, out]` (one bias row per
/// group). In place because `z` is always a matmul's fresh output: no allocation, no extra pass.
pub struct BiasAct<'a>(pub &'a Activation);

impl InplaceOp2 for BiasAct<'_> {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let width = *l1.dims().last().unwrap_or(&1);
        let z = f32_slice_mut(s1, l1, "bias-act")?;
        let b = f32_slice(s2, l2, "bias-act")?;
        let groups = b.len() / width.max(1);
        if groups == 0 || b.len() != groups * width || z.len() % b.len() != 0 {
            return Err(candle_core::Error::Msg(format!(
                "bias-act: bias {:?} does not fit {:?}",
                l2.dims(),
                l1.dims()
            )));
        }
        if let Activation::TanhBox { scale, center } = self.0 {
            if scale.len() != width || center.len() != width {
                return Err(candle_core::Error::Msg(format!(
                    "bias-act: an action box of {} dimensions for outputs of {width}",
                    scale.len()
                )));
            }
        }
        let per_group = z.len() / groups;
        for (zg, bg) in z.chunks_exact_mut(per_group).zip(b.chunks_exact(width)) {
            for zr in zg.chunks_exact_mut(width) {
                match self.0 {
                    Activation::Relu => zr.iter_mut().zip(bg).for_each(|(z, b)| *z = (*z + b).max(0.0)),
                    Activation::Identity => zr.iter_mut().zip(bg).for_each(|(z, b)| *z += b),
                    Activation::Tanh => zr.iter_mut().zip(bg).for_each(|(z, b)| *z = fast_tanh(*z + b)),
                    Activation::TanhBox { scale, center } => zr
                        .iter_mut()
                        .zip(bg)
                        .zip(scale.iter().zip(center))
                        .for_each(|((z, b), (s, c))| *z = (*z + b).tanh() * s + c),
                }
            }
        }
        Ok(())
    }
}

/// The gradient through an activation, in place: `dy <- dy * act'(y)`, from the activation's output `y`.
pub struct ActGrad<'a>(pub &'a Activation);

impl InplaceOp2 for ActGrad<'_> {
    fn name(&self) -> &'static str {
        "act-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        if *self.0 == Activation::Identity {
            return Ok(());
        }
        let dy = f32_slice_mut(s1, l1, "act-grad")?;
        let y = f32_slice(s2, l2, "act-grad")?;
        if dy.len() != y.len() {
            return Err(candle_core::Error::Msg("act-grad: operand sizes differ".into()));
        }
        match self.0 {
            // An unconditional store of a select vectorises; a conditional store does not.
            Activation::Relu => dy.iter_mut().zip(y).for_each(|(d, y)| *d = if *y > 0.0 { *d } else { 0.0 }),
            Activation::Identity => unreachable!("handled above"),
            Activation::Tanh => dy.iter_mut().zip(y).for_each(|(d, y)| *d *= 1.0 - y * y),
            // y = s tanh(z) + c  =>  dy/dz = s (1 - tanh^2) = s - (y - c)^2 / s, row by row.
            Activation::TanhBox { scale, center } => {
                let width = scale.len();
                if width == 0 || dy.len() % width != 0 {
                    return Err(candle_core::Error::Msg(format!(
                        "act-grad: {} values are no rows of an action box of {width} dimensions",
                        dy.len()
                    )));
                }
                for (dr, yr) in dy.chunks_exact_mut(width).zip(y.chunks_exact(width)) {
                    for ((d, y), (s, c)) in dr.iter_mut().zip(yr).zip(scale.iter().zip(center)) {
                        let t = y - c;
                        *d *= s - t * t / s;
                    }
                }
            }
        }
        Ok(())
    }
}

/// `tanh(x)` to within 5e-7 (8 ulp near +-1), as a rational function that vectorises: libm's
/// `tanhf` goes through `expm1f` one value at a time, and took 30% of a DAC update (its
/// discriminator has two tanh layers). The minimax coefficients are Eigen's
/// `generic_fast_tanh_float`, a degree-13 odd numerator over a degree-6 even denominator on
/// `[-9, 9]`, beyond which `tanh` rounds to +-1 in f32.
#[inline]
pub fn fast_tanh(x: f32) -> f32 {
    const NUM: [f32; 7] = [
        4.893_524_6e-3,
        6.372_619_3e-4,
        1.485_722_4e-5,
        5.122_297e-8,
        -8.604_672e-11,
        2.000_188e-13,
        -2.760_768_5e-16,
    ];
    const DEN: [f32; 4] = [4.893_525e-3, 2.268_434_6e-3, 1.185_347e-4, 1.198_258_4e-6];
    let x = x.clamp(-9.0, 9.0);
    let x2 = x * x;
    let p = NUM.iter().rev().fold(0.0, |acc, &c| acc * x2 + c) * x;
    let q = DEN.iter().rev().fold(0.0, |acc, &c| acc * x2 + c);
    (p / q).clamp(-1.0, 1.0)
}

/// Adam hyperparameters (PyTorch's formula, no weight decay).
#[derive(Debug, Clone, Copy)]
pub struct AdamHyper {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl AdamHyper {
    /// Step `t`'s bias corrections: `lr / (1 - beta1^t)` and `sqrt(1 - beta2^t)`.
    #[inline]
    pub fn corrections(&self, t: u64) -> (f32, f32) {
        let t = t as i32;
        (self.lr / (1.0 - self.beta1.powi(t)), (1.0 - self.beta2.powi(t)).sqrt())
    }

    /// One element's Adam step with `corrections` of its step: the moments, then the parameter.
    #[inline]
    pub fn step(&self, (step_size, bias2_sqrt): (f32, f32), p: &mut f32, g: f32, m: &mut f32, v: &mut f32) {
        *m = self.beta1 * *m + (1.0 - self.beta1) * g;
        *v = self.beta2 * *v + (1.0 - self.beta2) * g * g;
        *p -= step_size * *m / (v.sqrt() / bias2_sqrt + self.eps);
    }
}

/// One Adam step on a parameter tensor, in place; the moments are plain buffers of the same length.
pub struct AdamStep<'a> {
    pub hyper: AdamHyper,
    /// The step number after this update (1 for the first), for bias correction.
    pub t: u64,
    pub m: RefCell<&'a mut [f32]>,
    pub v: RefCell<&'a mut [f32]>,
}

impl InplaceOp2 for AdamStep<'_> {
    fn name(&self) -> &'static str {
        "adam-step"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let p = f32_slice_mut(s1, l1, "adam-step")?;
        let g = f32_slice(s2, l2, "adam-step")?;
        let mut m = self.m.borrow_mut();
        let mut v = self.v.borrow_mut();
        if p.len() != g.len() || m.len() != p.len() || v.len() != p.len() {
            return Err(candle_core::Error::Msg(
                "adam-step: parameter, gradient and moments differ in size".into(),
            ));
        }
        let corrections = self.hyper.corrections(self.t);
        for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            self.hyper.step(corrections, p, *g, m, v);
        }
        Ok(())
    }
}

/// Polyak averaging in place: `target <- target + tau (online - target)`.
pub struct Polyak(pub f32);

impl InplaceOp2 for Polyak {
    fn name(&self) -> &'static str {
        "polyak"
    }

    fn cpu_fwd(
        &self,
        s1: &mut CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<()> {
        let target = f32_slice_mut(s1, l1, "polyak")?;
        let online = f32_slice(s2, l2, "polyak")?;
        if target.len() != online.len() {
            return Err(candle_core::Error::Msg("polyak: target and online sizes differ".into()));
        }
        for (t, o) in target.iter_mut().zip(online) {
            *t += self.0 * (o - *t);
        }
        Ok(())
    }
}

/// Reads a tensor's values (any layout) into a host vector.
pub fn to_host(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.flatten_all()?.to_vec1::<f32>()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_tanh_is_within_a_few_ulp_of_tanh_everywhere() {
        // Every 1e-4 on [-12, 12] (both clamps and the tails) against f64's tanh: absolute error
        // under 5e-7 (8 ulp of values near 1; libm's tanhf: 1), relative error under 5e-7 near 0.
        let (mut worst_abs, mut worst_rel) = (0.0f64, 0.0f64);
        for i in -120_000..=120_000 {
            let x = i as f32 * 1e-4;
            let exact = (x as f64).tanh();
            let got = fast_tanh(x) as f64;
            worst_abs = worst_abs.max((got - exact).abs());
            if x.abs() < 0.5 && x != 0.0 {
                worst_rel = worst_rel.max(((got - exact) / exact).abs());
            }
            assert!(got.abs() <= 1.0, "tanh({x}) = {got}");
            assert_eq!(fast_tanh(-x), -fast_tanh(x), "odd at {x}");
        }
        assert!(worst_abs < 5e-7, "largest absolute error {worst_abs:e}");
        assert!(worst_rel < 5e-7, "largest relative error near 0 {worst_rel:e}");
        assert_eq!(fast_tanh(0.0), 0.0);
        assert_eq!((fast_tanh(1e30), fast_tanh(f32::NEG_INFINITY)), (1.0, -1.0));
        assert!(fast_tanh(f32::NAN).is_nan(), "a NaN stays visible to the learner's guard");
    }

    #[test]
    fn the_tanh_layer_and_its_gradient_in_place() {
        let z = Tensor::from_vec(vec![0.5f32, -1.0, 2.0, 0.0, 3.0, -0.25], (2, 3), &candle_core::Device::Cpu)
            .unwrap();
        let b = Tensor::from_vec(vec![0.1f32, 0.2, -0.3], (1, 3), &candle_core::Device::Cpu).unwrap();
        z.inplace_op2(&b, &BiasAct(&Activation::Tanh)).unwrap();
        let y = to_host(&z).unwrap();
        let expected = [0.6f64, -0.8, 1.7, 0.1, 3.2, -0.55].map(|v| v.tanh());
        for (got, want) in y.iter().zip(expected) {
            assert!((*got as f64 - want).abs() < 1e-6, "{y:?} vs {expected:?}");
        }
        let dy = Tensor::from_vec(vec![1.0f32, 2.0, -1.0, 0.5, 1.0, 4.0], (2, 3), &candle_core::Device::Cpu)
            .unwrap();
        dy.inplace_op2(&z, &ActGrad(&Activation::Tanh)).unwrap();
        let got = to_host(&dy).unwrap();
        for (i, (g, d)) in got.iter().zip([1.0f64, 2.0, -1.0, 0.5, 1.0, 4.0]).enumerate() {
            let want = d * (1.0 - expected[i] * expected[i]);
            assert!((*g as f64 - want).abs() < 1e-6, "{i}: {g} vs {want}");
        }
    }
}
