//! train: fits the paper's autoencoder and the head-position predictor on a dataset and reports what the code
//! is worth. Reads ndarray batches of frames (from [`crate::dataset`] through [`data`]), writes
//! `model.safetensors`, `codes.parquet`, `report.json`/`report.md` and PNG plots.
//!
//! | module | what |
//! |---|---|
//! | [`gemm`] | the two f32 matrix products of the convolutions, with run-time CPU dispatch |
//! | [`im2col`] | the 4×4 / stride-2 / pad-1 gather and its adjoint |
//! | [`conv`], [`norm`], [`linear`], [`param`] | layers with forward and backward passes |
//! | [`model`] | the autoencoder (the PyTorch peer's network, same state-dict names; or a keypoint bottleneck) |
//! | [`keypoints`] | spatial softmax and Gaussian maps, the layers of the keypoint bottleneck |
//! | [`links`] | the keypoint decoder's drawn links between its positions (`--keypoint-links`) |
//! | [`adam`] | the optimiser |
//! | [`background`] | the empty scene a frame is seen against: the dataset's, or each episode's own |
//! | [`data`] | a split's frames and poses, and the scaled image source the fit loop draws from |
//! | [`eval`], [`linalg`], [`predictor`] | probes, dynamics fit, neighbourhood; the head-position predictor and baselines |
//! | [`lstm`] | the paper's predictor: an LSTM over codes and commands |
//! | [`foreground`] | whether the reconstructions show the robot (error and IoU over the robot's pixels) |
//! | [`fit`], [`checkpoint`] | the fit loop; weights and resumable checkpoints as safetensors |

#![allow(
    clippy::many_single_char_names,
    reason = "layer and linear-algebra code uses the textbook names (x, y, z, a, w, b, n)"
)]
#![allow(
    clippy::needless_pass_by_value,
    reason = "ndarray views are cheap handles; layers take them by value, like slices"
)]
#![cfg_attr(
    test,
    allow(
        clippy::single_range_in_vec_init,
        reason = "tests use datasets of a single episode"
    )
)]

pub mod adam;
pub mod background;
pub mod checkpoint;
pub mod codes;
pub mod conv;
pub mod data;
pub(crate) mod eval;
pub mod experiment;
pub mod fit;
pub mod foreground;
pub(crate) mod gemm;
pub mod im2col;
pub mod keypoints;
pub(crate) mod kinematic;
pub(crate) mod linalg;
pub mod linear;
pub(crate) mod links;
pub mod lstm;
pub mod model;
pub mod norm;
pub(crate) mod param;
pub mod plots;
pub mod predictor;
pub mod report;

#[cfg(test)]
mod gradcheck;
