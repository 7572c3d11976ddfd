//! A group of `G` same-shaped MLPs (the actor: G = 1; the twin critics: G = 2) with hand-written
//! forward and backward passes over candle matmuls.
//!
//! Weights of layer `l` are one stacked tensor `[G, in, out]` and biases `[G, 1, out]`, so both twin
//! critics run as one batched matmul. No autograd graph is built: the forward pass keeps each layer's
//! input, the backward pass forms `dW = x^T dz` (a strided transpose view, no copy), `db = 1^T dz` (a
//! matmul, far faster on candle CPU than a reduction over the batch) and `dx = dz W^T`.

use candle_core::{DType, Device, Result, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::kernels::{ActGrad, Activation, BiasAct};
use crate::matmul::matmul;

/// One dense layer of the group: weight `[G, in, out]`, bias `[G, 1, out]`.
#[derive(Debug, Clone)]
pub struct Dense {
    pub weight: Tensor,
    pub bias: Tensor,
}

/// `G` MLPs with ReLU hidden layers and the given output activation.
#[derive(Debug, Clone)]
pub struct MlpGroup {
    pub groups: usize,
    pub dims: Vec<usize>,
    pub layers: Vec<Dense>,
    pub output: Activation,
}

/// What the forward pass keeps for the backward pass.
pub struct ForwardCache {
    /// The input of every layer (`[G, N, in]`; the first may be a stride-0 broadcast).
    pub inputs: Vec<Tensor>,
    /// The activated output of every layer.
    pub outputs: Vec<Tensor>,
}

impl ForwardCache {
    pub fn output(&self) -> &Tensor {
        self.outputs.last().expect("a network has at least one layer")
    }
}

/// Gradients of one group: `(dW, db)` per layer, same shapes as the parameters.
pub type Grads = Vec<(Tensor, Tensor)>;

impl MlpGroup {
    /// PyTorch's `nn.Linear` default initialisation, `U(-1/sqrt(in), 1/sqrt(in))` for weights and
    /// biases, drawn from `rng` network by network (so group 1 of a twin equals a second single net).
    pub fn new(rng: &mut ChaCha8Rng, groups: usize, dims: &[usize], output: Activation) -> Result<Self> {
        let pairs: Vec<(usize, usize)> = dims.windows(2).map(|w| (w[0], w[1])).collect();
        let mut w_vals: Vec<Vec<f32>> =
            pairs.iter().map(|(i, o)| Vec::with_capacity(groups * i * o)).collect();
        let mut b_vals: Vec<Vec<f32>> = pairs.iter().map(|(_, o)| Vec::with_capacity(groups * o)).collect();
        for _ in 0..groups {
            for (l, &(i, o)) in pairs.iter().enumerate() {
                let bound = 1.0 / (i as f32).sqrt();
                w_vals[l].extend((0..i * o).map(|_| rng.random_range(-bound..bound)));
                b_vals[l].extend((0..o).map(|_| rng.random_range(-bound..bound)));
            }
        }
        let layers = pairs
            .iter()
            .zip(w_vals.into_iter().zip(b_vals))
            .map(|(&(i, o), (w, b))| {
                Ok(Dense {
                    weight: Tensor::from_vec(w, (groups, i, o), &Device::Cpu)?,
                    bias: Tensor::from_vec(b, (groups, 1, o), &Device::Cpu)?,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { groups, dims: dims.to_vec(), layers, output })
    }

    /// A deep copy with its own storage (targets must not alias the online weights).
    pub fn deep_clone(&self) -> Result<Self> {
        let layers = self
            .layers
            .iter()
            .map(|d| Ok(Dense { weight: d.weight.copy()?, bias: d.bias.copy()? }))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { layers, ..self.clone() })
    }

    /// Only group `g` (a view, sharing storage).
    pub fn group(&self, g: usize) -> Result<Self> {
        let layers = self
            .layers
            .iter()
            .map(|d| Ok(Dense { weight: d.weight.narrow(0, g, 1)?, bias: d.bias.narrow(0, g, 1)? }))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { groups: 1, dims: self.dims.clone(), layers, output: self.output.clone() })
    }

    fn activation(&self, layer: usize) -> &Activation {
        static RELU: Activation = Activation::Relu;
        if layer + 1 == self.layers.len() {
            &self.output
        } else {
            &RELU
        }
    }

    /// Runs every group on the same input `x` (`[N, in]`), keeping what backward needs.
    pub fn forward(&self, x: &Tensor) -> Result<ForwardCache> {
        let (n, d) = x.dims2()?;
        let mut input = x.unsqueeze(0)?.broadcast_as((self.groups, n, d))?;
        let mut inputs = Vec::with_capacity(self.layers.len());
        let mut outputs = Vec::with_capacity(self.layers.len());
        for (l, layer) in self.layers.iter().enumerate() {
            let y = matmul(&input, &layer.weight)?;
            y.inplace_op2(&layer.bias, &BiasAct(self.activation(l)))?;
            inputs.push(input);
            input = y.clone();
            outputs.push(y);
        }
        Ok(ForwardCache { inputs, outputs })
    }

    /// Back-propagates `d_out` (`[G, N, out]`, the loss gradient w.r.t. the activated output; it is
    /// overwritten, so pass a tensor of your own).
    /// Returns the parameter gradients (when `param_grads`) and the gradient w.r.t. the input
    /// (`[G, N, in]`, when `input_grad`).
    pub fn backward(
        &self,
        cache: &ForwardCache,
        d_out: &Tensor,
        ones: &Tensor,
        param_grads: bool,
        input_grad: bool,
    ) -> Result<(Option<Grads>, Option<Tensor>)> {
        let mut grads = Vec::with_capacity(self.layers.len());
        let mut dy = d_out.clone();
        let mut dx = None;
        for l in (0..self.layers.len()).rev() {
            dy.inplace_op2(&cache.outputs[l], &ActGrad(self.activation(l)))?;
            let dz = &dy;
            if param_grads {
                let x = &cache.inputs[l];
                let dw = matmul(&x.t()?, dz)?;
                let n = dz.dim(1)?;
                let db = matmul(&ones.narrow(2, 0, n)?.broadcast_as((self.groups, 1, n))?, dz)?;
                grads.push((dw, db));
            }
            if l > 0 || input_grad {
                let prev = matmul(dz, &self.layers[l].weight.t()?)?;
                if l == 0 {
                    dx = Some(prev);
                } else {
                    dy = prev;
                }
            } else {
                break;
            }
        }
        grads.reverse();
        Ok((param_grads.then_some(grads), dx))
    }

    /// All parameter tensors, in a fixed order: `layers.{l}.weight`, `layers.{l}.bias`.
    pub fn named_params(&self) -> Vec<(String, &Tensor)> {
        self.layers
            .iter()
            .enumerate()
            .flat_map(|(l, d)| {
                [(format!("layers.{l}.weight"), &d.weight), (format!("layers.{l}.bias"), &d.bias)]
            })
            .collect()
    }

    pub fn num_params(&self) -> usize {
        self.layers.iter().map(|d| d.weight.elem_count() + d.bias.elem_count()).sum()
    }
}

/// A `[1, 1, n]` row of ones, for bias gradients as matmuls.
pub fn ones_row(n: usize) -> Result<Tensor> {
    Tensor::ones((1, 1, n), DType::F32, &Device::Cpu)
}
