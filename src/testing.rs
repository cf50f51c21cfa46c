//! Helpers for the unit tests only.

/// `n` bytes that do not compress, from a fixed linear congruential generator whose state `state` carries
/// on from call to call (each byte: the state's top eight bits after a step).
pub(crate) fn noise_bytes(state: &mut u64, n: usize) -> Vec<u8> {
    (0..n)
        .map(|_| {
            *state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (*state >> 56) as u8
        })
        .collect()
}
