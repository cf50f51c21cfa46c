//! train: one learnable tensor with its gradient, PyTorch name and shape; PyTorch's default initialisation.
//! Reads a seeded RNG, writes values the optimiser updates and `model.safetensors` stores.

use ndarray::Array2;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A learnable tensor. `value` and `grad` are stored as a matrix (rows = the first PyTorch axis, or the
/// flattened layout the layer multiplies with); `shape` is the PyTorch shape the tensor is exported with.
#[derive(Debug, Clone)]
pub struct Param {
    /// State-dict name relative to its layer, e.g. `weight`.
    pub name: &'static str,
    /// PyTorch shape, e.g. `[16, 3, 4, 4]` for a convolution; the product equals `value.len()`.
    pub shape: Vec<usize>,
    pub value: Array2<f32>,
    pub grad: Array2<f32>,
}

impl Param {
    /// A parameter of `rows × cols` filled with `fill`.
    #[must_use]
    pub fn constant(
        name: &'static str,
        shape: Vec<usize>,
        rows: usize,
        cols: usize,
        fill: f32,
    ) -> Self {
        assert_eq!(shape.iter().product::<usize>(), rows * cols);
        Param {
            name,
            shape,
            value: Array2::from_elem((rows, cols), fill),
            grad: Array2::zeros((rows, cols)),
        }
    }

    /// PyTorch's default for `Linear`, `Conv2d` and `ConvTranspose2d` weights and biases
    /// (`kaiming_uniform_(a = √5)` and the bias rule): uniform in ±1/√fan_in.
    #[must_use]
    pub(crate) fn uniform(
        name: &'static str,
        shape: Vec<usize>,
        rows: usize,
        cols: usize,
        fan_in: usize,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let bound = 1.0 / (fan_in as f32).sqrt();
        let mut p = Param::constant(name, shape, rows, cols, 0.0);
        p.value.mapv_inplace(|_| rng.random_range(-bound..bound));
        p
    }

    /// Number of scalars.
    #[must_use]
    pub fn len(&self) -> usize {
        self.value.len()
    }

    /// Whether the tensor holds no scalar.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.value.is_empty()
    }
}
