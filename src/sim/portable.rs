//! Portable transcendental functions for the simulation's state (gait, snake, scene, config checks): the
//! `libm` crate's pure-Rust implementations, whose results do not depend on the platform's C library or on
//! which of its variants (FMA or not) a CPU picks. With rapier2d's `enhanced-determinism` feature this makes the
//! simulated trajectories bit-identical across machines; `f64::sin` and friends call the platform's libm,
//! which may round differently on another OS or CPU. `sqrt` and the arithmetic operators are correctly rounded
//! by IEEE 754 everywhere and need no wrapper.

/// `libm` versions of the `f64` methods the simulation uses, named like them with a `_p` suffix.
pub(crate) trait Portable: Sized {
    fn sin_p(self) -> Self;
    fn cos_p(self) -> Self;
    fn sin_cos_p(self) -> (Self, Self);
    /// `self.atan2(x)`: the angle of (x, self).
    fn atan2_p(self, x: Self) -> Self;
    fn hypot_p(self, other: Self) -> Self;
}

impl Portable for f64 {
    fn sin_p(self) -> f64 {
        libm::sin(self)
    }
    fn cos_p(self) -> f64 {
        libm::cos(self)
    }
    fn sin_cos_p(self) -> (f64, f64) {
        libm::sincos(self)
    }
    fn atan2_p(self, x: f64) -> f64 {
        libm::atan2(self, x)
    }
    fn hypot_p(self, other: f64) -> f64 {
        libm::hypot(self, other)
    }
}

#[cfg(test)]
mod tests {
    use super::Portable;

    #[test]
    fn agrees_with_the_platform_to_an_ulp_or_two() {
        for i in -200..=200 {
            let x = f64::from(i) * 0.0371;
            let close = |a: f64, b: f64| {
                (a - b).abs() <= 4.0 * f64::EPSILON * a.abs().max(b.abs()).max(1.0)
            };
            assert!(close(x.sin_p(), x.sin()), "sin {x}");
            assert!(close(x.cos_p(), x.cos()), "cos {x}");
            let (s, c) = x.sin_cos_p();
            assert!(close(s, x.sin()) && close(c, x.cos()), "sin_cos {x}");
            assert!(close(x.atan2_p(1.5 - x), x.atan2(1.5 - x)), "atan2 {x}");
            assert!(
                close(x.hypot_p(2.0 * x + 1.0), x.hypot(2.0 * x + 1.0)),
                "hypot {x}"
            );
        }
    }
}
