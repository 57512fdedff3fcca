//! RelMobNet: relative camera pose regression (a siamese MobileNetV3-Large) on a
//! from-scratch tensor engine with hand-written WGSL kernels on wgpu.
//!
//! Layers, from the ground up: [`gpu`] (device, pool, pipelines, recording), [`Tensor`]
//! and [`autograd`], [`ops`] (one module per kernel family, each with an f64 CPU
//! reference), and [`optim`].

pub mod autograd;
pub mod bench;
pub mod classical;
pub mod data;
pub mod epipolar;
pub mod error;
pub mod eval;
pub mod fs;
#[doc(hidden)]
pub mod fuzzing;
pub mod gpu;
pub mod inference;
pub mod memory;
pub mod nn;
pub mod odometry;
pub mod ops;
pub mod optim;
pub mod plots;
pub mod pose;
pub mod preprocess;
pub mod pretrain;
pub mod report;
pub mod rng;
pub mod run;
pub mod scene_eval;
pub mod styled;
pub mod stylize;
pub mod tensor;
pub mod train;
pub mod weights;

pub use error::{Error, Result};
pub use gpu::{Gpu, GpuOptions};
pub use tensor::{Shape, Tensor};

/// The `wgpu` this engine is built with; a host application must use the same version.
pub use wgpu;
