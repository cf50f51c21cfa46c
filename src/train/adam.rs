//! train: the Adam optimiser (Kingma & Ba), exactly as `torch.optim.Adam` with default betas, no weight decay.
//! Reads parameter gradients, writes parameter values and its moment estimates.

use ndarray::Array2;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::param::Param;

/// Adam's hyper-parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub lr: f32,
    pub beta1: f32,
    pub beta2: f32,
    pub eps: f32,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam's state: the step count and the first and second moments of every parameter, in parameter order.
#[derive(Debug, Clone)]
pub struct Adam {
    pub config: AdamConfig,
    pub step: u64,
    pub m: Vec<Array2<f32>>,
    pub v: Vec<Array2<f32>>,
}

impl Adam {
    #[must_use]
    pub fn new(config: AdamConfig) -> Self {
        Adam {
            config,
            step: 0,
            m: Vec::new(),
            v: Vec::new(),
        }
    }

    /// One update of every parameter from its gradient.
    pub fn step(&mut self, params: &mut [&mut Param]) {
        self.step_where(params, &vec![true; params.len()]);
    }

    /// One update of the parameters `learn` marks (same order as `params`); the others, and their
    /// moments, are left as they are. The step count advances.
    pub fn step_where(&mut self, params: &mut [&mut Param], learn: &[bool]) {
        debug_assert_eq!(learn.len(), params.len(), "invariant: a flag per parameter");
        if self.m.len() != params.len() {
            self.m = params
                .iter()
                .map(|p| Array2::zeros(p.value.dim()))
                .collect();
            self.v = self.m.clone();
        }
        self.step += 1;
        let AdamConfig {
            lr,
            beta1,
            beta2,
            eps,
        } = self.config;
        let t = self.step as i32;
        let bias1 = 1.0 - f64::from(beta1).powi(t);
        let bias2_sqrt = (1.0 - f64::from(beta2).powi(t)).sqrt();
        let step_size = (f64::from(lr) / bias1) as f32;
        let bias2_sqrt = bias2_sqrt as f32;
        params
            .par_iter_mut()
            .zip(self.m.par_iter_mut())
            .zip(self.v.par_iter_mut())
            .zip(learn.par_iter())
            .filter(|(_, learn)| **learn)
            .for_each(|(((p, m), v), _)| {
                let (value, grad) = (&mut p.value, &p.grad);
                ndarray::Zip::from(value)
                    .and(grad)
                    .and(m)
                    .and(v)
                    .for_each(|x, &g, m, v| {
                        *m = beta1 * *m + (1.0 - beta1) * g;
                        *v = beta2 * *v + (1.0 - beta2) * g * g;
                        let denom = v.sqrt() / bias2_sqrt + eps;
                        *x -= step_size * *m / denom;
                    });
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_steps_match_a_hand_computation() {
        // One scalar, g = 0.5 then g = -1.0, lr 0.1.
        let mut p = Param::constant("w", vec![1], 1, 1, 1.0);
        let mut adam = Adam::new(AdamConfig {
            lr: 0.1,
            ..AdamConfig::default()
        });
        p.grad[[0, 0]] = 0.5;
        adam.step(&mut [&mut p]);
        // m = 0.05, v = 0.00025; m̂ = 0.5, v̂ = 0.25 → step 0.1 · 0.5 / (0.5 + 1e-8) ≈ 0.1.
        assert!((p.value[[0, 0]] - 0.9).abs() < 1e-6, "{}", p.value[[0, 0]]);
        p.grad[[0, 0]] = -1.0;
        adam.step(&mut [&mut p]);
        let m: f64 = 0.9 * 0.05 - 0.1;
        let v: f64 = 0.999 * 0.00025 + 0.001 * 1.0;
        let m_hat = m / (1.0 - 0.81);
        let v_hat = v / (1.0 - 0.999f64.powi(2));
        let expected = 0.9 - 0.1 * m_hat / (v_hat.sqrt() + 1e-8);
        assert!(
            (f64::from(p.value[[0, 0]]) - expected).abs() < 1e-6,
            "{} vs {expected}",
            p.value[[0, 0]]
        );
        assert_eq!(adam.step, 2);
    }
}
