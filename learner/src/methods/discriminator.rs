//! DAC's discriminator (Kostrikov et al. 2019, `gail.py`): an MLP with two tanh hidden layers on a
//! row `[s ⊕ absorbing flag, a]` and one logit, trained with Adam to tell expert rows (label 1) from
//! policy rows (label 0) by sigmoid cross-entropy, plus the gradient penalty
//! `lambda mean_b (||grad_x D(x_b)|| - 1)^2` on random interpolates `x_b` of expert and policy rows.
//!
//! The penalty's gradient w.r.t. the weights is a second derivative of `D`. candle detaches the
//! gradients it computes ("second order derivatives ... are out of scope", candle-core 0.11
//! `backprop.rs`), so both passes are written by hand here, row-major with `x` `[B, in]`:
//!
//! ```text
//! forward  Z1 = X W1 + b1, H1 = tanh Z1, Z2 = H1 W2 + b2, H2 = tanh Z2, D = H2 w3 + b3; S = 1 - H^2
//! grad_x D  D2 = S2 * w3^T, U1 = D2 W2^T, D1 = U1 * S1, G = D1 W1^T                         [B, in]
//! penalty  P = lambda / B sum_b (|G_b| - 1)^2;  Gamma = dP/dG = 2 lambda / B (|G_b| - 1) / |G_b| G_b
//! back     R1 = Gamma W1,  A1 = R1 * S1,  R2 = A1 W2
//!          dW1 = Gamma^T D1 + X^T X1,   X1 = R1 * U1 * (-2 H1 S1) + (Y2 W2^T) * S1,   db1 = sum X1
//!          dW2 = A1^T D2 + H1^T Y2,     Y2 = R2 * w3^T * (-2 H2 S2),                  db2 = sum Y2
//!          dw3 = sum_b (R2 * S2)^T,     db3 = 0
//! ```
//! (`*` elementwise; `d tanh(z)/dz = S`, `dS/dz = -2 H S`). Tests check every gradient against
//! central finite differences of the loss itself.

use candle_core::{Device, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::kernels::{to_host, ActGrad, Activation, AdamHyper, AdamStep, BiasAct};
use crate::mlp::ones_row;

/// `(dW, db)` of each of the three layers, shaped like the parameters.
pub type DiscGrads = Vec<(Tensor, Tensor)>;

/// The discriminator's weights: `(W [in, out], b [1, out])` for its three layers.
#[derive(Debug, Clone)]
pub struct Discriminator {
    pub layers: Vec<(Tensor, Tensor)>,
}

/// The activations of one forward pass.
struct Pass {
    x: Tensor,
    h1: Tensor,
    h2: Tensor,
    logit: Tensor,
}

/// What one discriminator update reports.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DiscTerms {
    /// Mean cross-entropy of the expert rows plus that of the policy rows.
    pub classification: f32,
    /// The weighted gradient penalty.
    pub penalty: f32,
    /// Mean `sigmoid(D)` over expert rows and over policy rows.
    pub expert_prob: f32,
    pub policy_prob: f32,
}

/// A 2-D matmul on the learner's AVX-512 kernel where it applies (candle's matmul elsewhere).
fn mm(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    crate::matmul::matmul(&a.unsqueeze(0)?, &b.unsqueeze(0)?)?.squeeze(0)
}

/// The sums over rows of `t` (`[N, w]`), as `[1, w]`: a matmul by a row of ones, as the TD3
/// networks' bias gradients (candle's strided reduction over the first dimension is slower).
fn column_sums(t: &Tensor) -> candle_core::Result<Tensor> {
    mm(&ones_row(t.dim(0)?)?.squeeze(0)?, t)
}

/// `1 - h^2`, the slope `tanh'(z)` at `h = tanh(z)`.
fn tanh_slope(h: &Tensor) -> candle_core::Result<Tensor> {
    let s = h.ones_like()?;
    s.inplace_op2(h, &ActGrad(&Activation::Tanh))?;
    Ok(s)
}

/// `log(1 + e^z)` without overflow.
fn softplus(z: f32) -> f32 {
    z.max(0.0) + (-z.abs()).exp().ln_1p()
}

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

impl Discriminator {
    /// PyTorch's `nn.Linear` initialisation, `U(-1/sqrt(in), 1/sqrt(in))`, drawn from `rng`.
    pub fn new(rng: &mut ChaCha8Rng, input: usize, hidden: [usize; 2]) -> candle_core::Result<Self> {
        let dims = [input, hidden[0], hidden[1], 1];
        let layers = dims
            .windows(2)
            .map(|w| {
                let bound = 1.0 / (w[0] as f32).sqrt();
                let wv: Vec<f32> = (0..w[0] * w[1]).map(|_| rng.random_range(-bound..bound)).collect();
                let bv: Vec<f32> = (0..w[1]).map(|_| rng.random_range(-bound..bound)).collect();
                Ok((
                    Tensor::from_vec(wv, (w[0], w[1]), &Device::Cpu)?,
                    Tensor::from_vec(bv, (1, w[1]), &Device::Cpu)?,
                ))
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Discriminator { layers })
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.layers[0].0.dims()[0]
    }

    fn pass(&self, x: &Tensor) -> candle_core::Result<Pass> {
        let [(w1, b1), (w2, b2), (w3, b3)] = &self.layers[..] else {
            return Err(candle_core::Error::Msg("a discriminator has three layers".into()));
        };
        // Bias and tanh in place on each matmul's fresh output.
        let h1 = mm(x, w1)?;
        h1.inplace_op2(b1, &BiasAct(&Activation::Tanh))?;
        let h2 = mm(&h1, w2)?;
        h2.inplace_op2(b2, &BiasAct(&Activation::Tanh))?;
        let logit = mm(&h2, w3)?.broadcast_add(b3)?;
        Ok(Pass { x: x.clone(), h1, h2, logit })
    }

    /// The logit `D(x)` of each row of `x` (`[N, in]`): DAC's reward.
    pub fn logits(&self, x: &Tensor) -> candle_core::Result<Vec<f32>> {
        to_host(&self.pass(x)?.logit)
    }

    /// The plain backward pass of `d_logit` (`[N, 1]`, the loss gradient w.r.t. the logits).
    fn backward(&self, p: &Pass, d_logit: &Tensor) -> candle_core::Result<DiscGrads> {
        let (w2, w3) = (&self.layers[1].0, &self.layers[2].0);
        let dw3 = mm(&p.h2.t()?, d_logit)?;
        let db3 = column_sums(d_logit)?;
        let dz2 = mm(d_logit, &w3.t()?)?;
        dz2.inplace_op2(&p.h2, &ActGrad(&Activation::Tanh))?;
        let dw2 = mm(&p.h1.t()?, &dz2)?;
        let db2 = column_sums(&dz2)?;
        let dz1 = mm(&dz2, &w2.t()?)?;
        dz1.inplace_op2(&p.h1, &ActGrad(&Activation::Tanh))?;
        let dw1 = mm(&p.x.t()?, &dz1)?;
        let db1 = column_sums(&dz1)?;
        Ok(vec![(dw1, db1), (dw2, db2), (dw3, db3)])
    }

    /// The classification loss of expert rows (label 1) and policy rows (label 0), each a mean, and
    /// its gradient.
    pub fn classification(
        &self,
        expert: &Tensor,
        policy: &Tensor,
    ) -> candle_core::Result<(DiscTerms, DiscGrads)> {
        let (ne, np) = (expert.dim(0)?, policy.dim(0)?);
        let x = Tensor::cat(&[expert, policy], 0)?;
        let p = self.pass(&x)?;
        let logits = to_host(&p.logit)?;
        let mut terms = DiscTerms::default();
        let mut d = Vec::with_capacity(ne + np);
        for (i, &l) in logits.iter().enumerate() {
            let (label, n) = if i < ne { (1.0, ne) } else { (0.0, np) };
            // Cross-entropy of sigmoid(l) against the label: softplus(-l) for 1, softplus(l) for 0.
            let ce = if i < ne { softplus(-l) } else { softplus(l) };
            terms.classification += ce / n as f32;
            let s = sigmoid(l);
            if i < ne {
                terms.expert_prob += s / ne as f32;
            } else {
                terms.policy_prob += s / np as f32;
            }
            d.push((s - label) / n as f32);
        }
        let d = Tensor::from_vec(d, (ne + np, 1), &Device::Cpu)?;
        Ok((terms, self.backward(&p, &d)?))
    }

    /// `grad_x D` for each row of `x`, `[B, in]`, with the pieces the penalty's gradient reuses.
    fn input_gradient_parts(&self, p: &Pass) -> candle_core::Result<[Tensor; 6]> {
        let (w1, w2, w3) = (&self.layers[0].0, &self.layers[1].0, &self.layers[2].0);
        let (s1, s2) = (tanh_slope(&p.h1)?, tanh_slope(&p.h2)?);
        let d2 = s2.broadcast_mul(&w3.t()?)?;
        let u1 = mm(&d2, &w2.t()?)?;
        let d1 = u1.mul(&s1)?;
        let g = mm(&d1, &w1.t()?)?;
        Ok([g, s1, s2, d2, u1, d1])
    }

    /// `grad_x D(x)` for each row of `x` (`[B, in]`).
    pub fn input_gradient(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let [g, ..] = self.input_gradient_parts(&self.pass(x)?)?;
        Ok(g)
    }

    /// The gradient penalty `weight * mean_b (||grad_x D(x_b)|| - 1)^2` on the rows of `x`, and its
    /// gradient w.r.t. every parameter (the module doc's derivation).
    pub fn gradient_penalty(&self, x: &Tensor, weight: f32) -> candle_core::Result<(f32, DiscGrads)> {
        let (w1, w2, w3) = (&self.layers[0].0, &self.layers[1].0, &self.layers[2].0);
        let b = x.dim(0)?;
        let p = self.pass(x)?;
        let [g, s1, s2, d2, u1, d1] = self.input_gradient_parts(&p)?;
        let g_host = to_host(&g)?;
        let width = x.dim(1)?;
        let mut penalty = 0.0;
        let mut coeff = Vec::with_capacity(b);
        for row in g_host.chunks_exact(width) {
            let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
            penalty += weight * (norm - 1.0) * (norm - 1.0) / b as f32;
            // d/dg (|g| - 1)^2 = 2 (|g| - 1) g / |g|; a zero gradient has no direction to follow.
            coeff.push(if norm > 0.0 { 2.0 * weight * (norm - 1.0) / (norm * b as f32) } else { 0.0 });
        }
        let gamma = g.broadcast_mul(&Tensor::from_vec(coeff, (b, 1), &Device::Cpu)?)?;
        let r1 = mm(&gamma, w1)?;
        let a1 = r1.mul(&s1)?;
        let r2 = mm(&a1, w2)?;
        let minus_2hs = |h: &Tensor, s: &Tensor| h.mul(s)?.affine(-2.0, 0.0);
        let y2 = r2.broadcast_mul(&w3.t()?)?.mul(&minus_2hs(&p.h2, &s2)?)?;
        let x1 = r1.mul(&u1)?.mul(&minus_2hs(&p.h1, &s1)?)?.add(&mm(&y2, &w2.t()?)?.mul(&s1)?)?;
        let dw1 = mm(&gamma.t()?, &d1)?.add(&mm(&x.t()?, &x1)?)?;
        let db1 = column_sums(&x1)?;
        let dw2 = mm(&a1.t()?, &d2)?.add(&mm(&p.h1.t()?, &y2)?)?;
        let db2 = column_sums(&y2)?;
        let dw3 = column_sums(&r2.mul(&s2)?)?.t()?.contiguous()?;
        let db3 = Tensor::zeros((1, 1), candle_core::DType::F32, &Device::Cpu)?;
        Ok((penalty, vec![(dw1, db1), (dw2, db2), (dw3, db3)]))
    }
}

/// Adam over the discriminator's parameters (PyTorch's formula), moments as host buffers.
#[derive(Debug, Clone)]
pub struct DiscAdam {
    pub hyper: AdamHyper,
    pub step: u64,
    pub m: Vec<Vec<f32>>,
    pub v: Vec<Vec<f32>>,
}

impl DiscAdam {
    pub fn new(disc: &Discriminator, hyper: AdamHyper) -> Self {
        let sizes: Vec<usize> =
            disc.layers.iter().flat_map(|(w, b)| [w.elem_count(), b.elem_count()]).collect();
        DiscAdam {
            hyper,
            step: 0,
            m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
        }
    }

    /// One step with the sum of `grads` (each shaped like the parameters).
    pub fn apply(&mut self, disc: &Discriminator, grads: &[&DiscGrads]) -> candle_core::Result<()> {
        self.step += 1;
        let params = disc.layers.iter().flat_map(|(w, b)| [w, b]);
        for (k, p) in params.enumerate() {
            let (l, bias) = (k / 2, k % 2 == 1);
            let mut total: Option<Tensor> = None;
            for g in grads {
                let t = if bias { &g[l].1 } else { &g[l].0 };
                total = Some(match total {
                    None => t.clone(),
                    Some(sum) => sum.add(t)?,
                });
            }
            let Some(total) = total else { continue };
            let op = AdamStep {
                hyper: self.hyper,
                t: self.step,
                m: self.m[k].as_mut_slice().into(),
                v: self.v[k].as_mut_slice().into(),
            };
            p.inplace_op2(&total.contiguous()?, &op)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    const IN: usize = 4;

    fn tiny() -> (Discriminator, Tensor, Tensor) {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let d = Discriminator::new(&mut rng, IN, [6, 5]).unwrap();
        // Scale the weights up so the gradient norms straddle 1 (the penalty's kink is away).
        let layers = d.layers.iter().map(|(w, b)| (w.affine(2.5, 0.0).unwrap(), b.clone())).collect();
        let d = Discriminator { layers };
        let x: Vec<f32> = (0..7 * IN).map(|_| rng.random_range(-1.5..1.5)).collect();
        let y: Vec<f32> = (0..5 * IN).map(|_| rng.random_range(-1.5..1.5)).collect();
        (
            d,
            Tensor::from_vec(x, (7, IN), &Device::Cpu).unwrap(),
            Tensor::from_vec(y, (5, IN), &Device::Cpu).unwrap(),
        )
    }

    /// `d` with parameter `k` (W1, b1, W2, b2, w3, b3) nudged by `delta` at flat index `i`.
    fn nudged(d: &Discriminator, k: usize, i: usize, delta: f32) -> Discriminator {
        let mut out = d.clone();
        let (l, bias) = (k / 2, k % 2 == 1);
        let t = if bias { &d.layers[l].1 } else { &d.layers[l].0 };
        let mut v = to_host(t).unwrap();
        v[i] += delta;
        let new = Tensor::from_vec(v, t.shape(), &Device::Cpu).unwrap();
        if bias {
            out.layers[l].1 = new;
        } else {
            out.layers[l].0 = new;
        }
        out
    }

    fn check(d: &Discriminator, grads: &DiscGrads, loss: impl Fn(&Discriminator) -> f32, what: &str) {
        let eps = 1e-3;
        let mut checked = 0;
        for (k, g) in grads.iter().flat_map(|(w, b)| [w, b]).enumerate() {
            for (i, gi) in to_host(g).unwrap().into_iter().enumerate() {
                let fd = (loss(&nudged(d, k, i, eps)) - loss(&nudged(d, k, i, -eps))) / (2.0 * eps);
                assert!(
                    (fd - gi).abs() <= 2e-3 + 2e-2 * gi.abs(),
                    "{what}: param {k} index {i}: fd {fd} vs {gi}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, IN * 6 + 6 + 6 * 5 + 5 + 5 + 1, "every parameter");
    }

    #[test]
    fn the_input_gradient_matches_finite_differences_of_the_logit() {
        let (d, x, _) = tiny();
        let g = to_host(&d.input_gradient(&x).unwrap()).unwrap();
        let xs = to_host(&x).unwrap();
        for i in 0..xs.len() {
            let at = |delta: f32| {
                let mut v = xs.clone();
                v[i] += delta;
                d.logits(&Tensor::from_vec(v, (7, IN), &Device::Cpu).unwrap()).unwrap()[i / IN]
            };
            let fd = (at(1e-3) - at(-1e-3)) / 2e-3;
            assert!((fd - g[i]).abs() < 2e-3 + 1e-2 * g[i].abs(), "input {i}: fd {fd} vs {}", g[i]);
        }
    }

    #[test]
    fn the_gradient_penalty_and_its_hand_derived_gradient_match_finite_differences() {
        let (d, x, _) = tiny();
        let (penalty, grads) = d.gradient_penalty(&x, 10.0).unwrap();
        // The penalty itself against its definition on the input gradient.
        let g = to_host(&d.input_gradient(&x).unwrap()).unwrap();
        let norms: Vec<f32> =
            g.chunks_exact(IN).map(|r| r.iter().map(|v| v * v).sum::<f32>().sqrt()).collect();
        assert!(
            norms.iter().any(|&n| n > 1.05) && norms.iter().any(|&n| n < 0.8),
            "norms {norms:?} do not straddle 1 (both signs of n - 1 are to be checked)"
        );
        let expected = 10.0 * norms.iter().map(|n| (n - 1.0) * (n - 1.0)).sum::<f32>() / norms.len() as f32;
        assert!((penalty - expected).abs() < 1e-4 * expected.max(1.0), "{penalty} vs {expected}");
        check(&d, &grads, |d| d.gradient_penalty(&x, 10.0).unwrap().0, "gradient penalty");
    }

    #[test]
    fn the_classification_gradient_matches_finite_differences() {
        let (d, expert, policy) = tiny();
        let (terms, grads) = d.classification(&expert, &policy).unwrap();
        let logits = |t: &Tensor| d.logits(t).unwrap();
        let by_hand = logits(&expert).iter().map(|&l| (1.0 + (-l).exp()).ln()).sum::<f32>() / 7.0
            + logits(&policy).iter().map(|&l| (1.0 + l.exp()).ln()).sum::<f32>() / 5.0;
        assert!((terms.classification - by_hand).abs() < 1e-5, "{} vs {by_hand}", terms.classification);
        check(&d, &grads, |d| d.classification(&expert, &policy).unwrap().0.classification, "classification");
    }

    #[test]
    fn adam_on_both_losses_separates_expert_from_policy_rows() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let disc = Discriminator::new(&mut rng, 2, [16, 16]).unwrap();
        let mut adam = DiscAdam::new(&disc, AdamHyper { lr: 1e-2, beta1: 0.9, beta2: 0.999, eps: 1e-8 });
        // Expert rows around (1, 1), policy rows around (-1, -1).
        let cloud = |c: f32, rng: &mut ChaCha8Rng| {
            let v: Vec<f32> = (0..64).map(|_| c + rng.random_range(-0.3..0.3)).collect();
            Tensor::from_vec(v, (32, 2), &Device::Cpu).unwrap()
        };
        let (expert, policy) = (cloud(1.0, &mut rng), cloud(-1.0, &mut rng));
        let mut last = DiscTerms::default();
        for _ in 0..300 {
            let (terms, class) = disc.classification(&expert, &policy).unwrap();
            let mix = expert.affine(0.5, 0.0).unwrap().add(&policy.affine(0.5, 0.0).unwrap()).unwrap();
            let (_, gp) = disc.gradient_penalty(&mix, 10.0).unwrap();
            adam.apply(&disc, &[&class, &gp]).unwrap();
            last = terms;
        }
        assert!(last.expert_prob > 0.9 && last.policy_prob < 0.1, "{last:?}");
    }
}
