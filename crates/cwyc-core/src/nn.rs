//! Small dense networks with seeded initialisation.
//!
//! candle's CPU random number generator cannot be seeded (`Device::Cpu.set_seed` fails and
//! `Tensor::randn` draws from the thread RNG), so every initial weight here is drawn from our
//! own [`Rng`] and turned into a tensor. Weights are stored `(in, out)` and applied as `x·W + b`
//! (no transpose in the forward pass, unlike `candle_nn::Linear`'s `x·Wᵀ`; `docs/sac.md` P9).

use candle_core::{D, DType, Device, Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::rng::Rng;

/// Hidden-layer activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `max(0, x)`.
    Relu,
    /// `tanh(x)`.
    Tanh,
}

/// A dense layer `y = x·W + b` with `W: (in, out)` and `b: (1, out)`.
#[derive(Clone, Debug)]
pub struct Linear {
    /// Weight, shape `(in, out)`.
    pub w: Var,
    /// Bias, shape `(1, out)`.
    pub b: Var,
}

impl Linear {
    /// PyTorch's default initialisation (`nn.Linear`): weights and biases uniform in
    /// `±1/√in`, drawn from `rng`.
    pub fn init(
        input: usize,
        output: usize,
        rng: &mut Rng,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let bound = 1.0 / (input as f32).sqrt();
        Self::init_uniform(input, output, bound, bound, rng, dev)
    }

    /// Weights uniform in `±w_bound`, biases uniform in `±b_bound`.
    pub fn init_uniform(
        input: usize,
        output: usize,
        w_bound: f32,
        b_bound: f32,
        rng: &mut Rng,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let w: Vec<f32> = (0..input * output)
            .map(|_| rng.uniform_range(-w_bound, w_bound))
            .collect();
        let b: Vec<f32> = (0..output)
            .map(|_| rng.uniform_range(-b_bound, b_bound))
            .collect();
        Ok(Self {
            w: Var::from_vec(w, (input, output), dev)?,
            b: Var::from_vec(b, (1, output), dev)?,
        })
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.w.dims()[0]
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.w.dims()[1]
    }

    /// `x·W + b`.
    ///
    /// # Shapes
    /// `x: (batch, in)` → `(batch, out)`.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.matmul(self.w.as_tensor())?
            .broadcast_add(self.b.as_tensor())
    }
}

/// A multi-layer perceptron: hidden layers with an activation, then a linear output layer.
#[derive(Clone, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    activation: Activation,
}

impl Mlp {
    /// An MLP `input → hidden[0] → … → output` with PyTorch-default initialisation from `rng`.
    pub fn init(
        input: usize,
        hidden: &[usize],
        output: usize,
        activation: Activation,
        rng: &mut Rng,
        dev: &Device,
    ) -> candle_core::Result<Self> {
        let mut dims = vec![input];
        dims.extend_from_slice(hidden);
        dims.push(output);
        let layers = dims
            .windows(2)
            .map(|w| Linear::init(w[0], w[1], rng, dev))
            .collect::<candle_core::Result<_>>()?;
        Ok(Self { layers, activation })
    }

    /// The layers, input first.
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    /// The hidden layers' activation.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// All parameters in a fixed order (`W₀, b₀, W₁, b₁, …`), for optimisers and checkpoints.
    pub fn vars(&self) -> Vec<Var> {
        self.layers
            .iter()
            .flat_map(|l| [l.w.clone(), l.b.clone()])
            .collect()
    }

    /// Forward pass.
    ///
    /// # Shapes
    /// `x: (batch, input)` → `(batch, output)`.
    pub fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let mut h = x.clone();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            h = l.forward(&h)?;
            if i < last {
                h = match self.activation {
                    Activation::Relu => h.relu()?,
                    Activation::Tanh => h.tanh()?,
                };
            }
        }
        Ok(h)
    }
}

/// Copies every parameter into host vectors, in order (for checkpoints).
pub fn export_vars(vars: &[Var]) -> candle_core::Result<Vec<Vec<f32>>> {
    vars.iter()
        .map(|v| v.as_tensor().flatten_all()?.to_vec1::<f32>())
        .collect()
}

/// Writes host vectors back into parameters, checking every length.
pub fn import_vars(vars: &[Var], data: &[Vec<f32>]) -> candle_core::Result<()> {
    if vars.len() != data.len() {
        candle_core::bail!(
            "expected {} parameter tensors, got {}",
            vars.len(),
            data.len()
        );
    }
    for (v, d) in vars.iter().zip(data) {
        if v.elem_count() != d.len() {
            candle_core::bail!(
                "parameter of shape {:?} cannot take {} values",
                v.dims(),
                d.len()
            );
        }
        v.set(&Tensor::from_slice(d, v.shape(), v.device())?)?;
    }
    Ok(())
}

/// Whether every parameter is finite.
pub fn all_finite(vars: &[Var]) -> candle_core::Result<bool> {
    for v in vars {
        if !v
            .as_tensor()
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .all(|x| x.is_finite())
        {
            return Ok(false);
        }
    }
    Ok(true)
}

/// Mean squared error `mean((a - b)²)` over all elements.
pub fn mse(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    (a - b)?.sqr()?.mean_all()
}

/// Row-wise sum over the last dimension, keeping it: `(n, d)` → `(n, 1)`.
pub fn row_sum(x: &Tensor) -> candle_core::Result<Tensor> {
    x.sum_keepdim(D::Minus1)
}

/// A `(rows, cols)` f32 tensor from a row-major slice.
pub fn matrix(data: &[f32], rows: usize, cols: usize, dev: &Device) -> candle_core::Result<Tensor> {
    Tensor::from_slice(data, (rows, cols), dev)?.to_dtype(DType::F32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_weights_and_round_trip() {
        let dev = Device::Cpu;
        let a = Mlp::init(
            3,
            &[8, 8],
            2,
            Activation::Relu,
            &mut Rng::seed_from_u64(5),
            &dev,
        )
        .unwrap();
        let b = Mlp::init(
            3,
            &[8, 8],
            2,
            Activation::Relu,
            &mut Rng::seed_from_u64(5),
            &dev,
        )
        .unwrap();
        let c = Mlp::init(
            3,
            &[8, 8],
            2,
            Activation::Relu,
            &mut Rng::seed_from_u64(6),
            &dev,
        )
        .unwrap();
        let (ea, eb, ec) = (
            export_vars(&a.vars()).unwrap(),
            export_vars(&b.vars()).unwrap(),
            export_vars(&c.vars()).unwrap(),
        );
        assert_eq!(ea, eb);
        assert_ne!(ea, ec);
        import_vars(&c.vars(), &ea).unwrap();
        assert_eq!(export_vars(&c.vars()).unwrap(), ea);
        assert!(import_vars(&c.vars(), &ea[1..]).is_err());
        let x = matrix(&[1.0, 2.0, 3.0, -1.0, 0.0, 1.0], 2, 3, &dev).unwrap();
        assert_eq!(a.forward(&x).unwrap().dims(), &[2, 2]);
        assert!(all_finite(&a.vars()).unwrap());
    }
}
