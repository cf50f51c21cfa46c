//! train: a fully connected layer `y = W x (+ b)` on feature-major batches (`features × B`).
//! Reads the layer input, writes its output and, backwards, the weight, bias and input gradients.

use ndarray::linalg::general_mat_mul;
use ndarray::{ArrayView2, ArrayViewMut2, Axis};
use rand_chacha::ChaCha8Rng;

use super::param::Param;

/// `Linear(inputs, outputs, bias)` with PyTorch's `[outputs, inputs]` weight.
#[derive(Debug, Clone)]
pub(crate) struct Linear {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Param,
    pub bias: Option<Param>,
}

impl Linear {
    #[must_use]
    pub fn new(inputs: usize, outputs: usize, bias: bool, rng: &mut ChaCha8Rng) -> Self {
        let weight = Param::uniform(
            "weight",
            vec![outputs, inputs],
            outputs,
            inputs,
            inputs,
            rng,
        );
        let bias = bias.then(|| Param::uniform("bias", vec![outputs], outputs, 1, inputs, rng));
        Linear {
            inputs,
            outputs,
            weight,
            bias,
        }
    }

    /// `y = W x + b` for `x` of `inputs × B`, `y` of `outputs × B`.
    pub fn forward(&self, x: ArrayView2<'_, f32>, mut y: ArrayViewMut2<'_, f32>) {
        general_mat_mul(1.0, &self.weight.value, &x, 0.0, &mut y);
        if let Some(b) = &self.bias {
            y += &b.value;
        }
    }

    /// Writes `weight.grad`, `bias.grad` (overwritten) and, when given, `dx = Wᵀ dy`.
    pub fn backward(
        &mut self,
        x: ArrayView2<'_, f32>,
        dy: ArrayView2<'_, f32>,
        dx: Option<ArrayViewMut2<'_, f32>>,
    ) {
        general_mat_mul(1.0, &dy, &x.t(), 0.0, &mut self.weight.grad);
        if let Some(b) = self.bias.as_mut() {
            b.grad.assign(&dy.sum_axis(Axis(1)).insert_axis(Axis(1)));
        }
        if let Some(mut dx) = dx {
            general_mat_mul(1.0, &self.weight.value.t(), &dy, 0.0, &mut dx);
        }
    }
}
