//! RelMobNet: relative camera pose regression (a siamese MobileNetV3-Large) on a
//! from-scratch tensor engine with hand-written WGSL kernels on wgpu.
//!
//! Layers, from the ground up: [`gpu`] (device, pool, pipelines, recording), [`Tensor`]
//! and [`autograd`], [`ops`] (one module per kernel family, each with an f64 CPU
//! reference), and [`optim`]; on them [`nn`] (the model), [`weights`] (safetensors in
//! torchvision's names), [`data`], [`train`] (one [`train::Trainer::step`]) and [`eval`].
//!
//! # Where to start
//!
//! - [`Gpu::new`] opens an adapter of its own; [`Gpu::from_device`] runs inside a host
//!   application's wgpu device and queue (`examples/embed_wgpu.rs`).
//! - [`nn::RelMobNet`] is the model; [`weights::load`] reads a checkpoint or, with
//!   [`weights::LoadScope::Backbone`], a backbone such as the shipped
//!   `weights/relmobnet_backbone.safetensors`.
//! - [`nn::RelMobNet::predict`] gives one pair's [`nn::RelativePose`];
//!   [`inference::predict_files`] does the same from image files.
//! - [`train::train`] runs the paper's training procedure over a [`train::TrainConfig`];
//!   [`train::Trainer`] is its single step, for a loop of your own.
//!
//! ```
//! use relmobnet::nn::RelMobNet;
//! use relmobnet::weights::{self, LoadScope};
//! use relmobnet::{Gpu, Tensor};
//!
//! # fn main() -> relmobnet::Result<()> {
//! let gpu = Gpu::new()?;
//! let mut model = RelMobNet::new(&gpu, 0)?;
//! let backbone = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/relmobnet_backbone.safetensors");
//! weights::load(&gpu, &mut model, &backbone, LoadScope::Backbone)?;
//! // Two images, normalised as torchvision's ImageNet weights expect, [1, 3, H, W].
//! let (h, w) = (96, 170);
//! let image = |shift: f32| -> relmobnet::Result<Tensor> {
//!     let pixels: Vec<f32> = (0..3 * h * w).map(|i| ((i % w) as f32 / w as f32 - 0.5 + shift).sin()).collect();
//!     Tensor::from_slice(&gpu, &pixels, [1, 3, h, w])
//! };
//! let pose = model.predict(&image(0.0)?, &image(0.1)?)?;
//! let norm: f64 = pose.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
//! assert!((norm - 1.0).abs() < 1e-6, "the rotation is a unit quaternion");
//! assert!(pose.translation.iter().all(|v| v.is_finite()));
//! # Ok(())
//! # }
//! ```

pub mod autograd;
pub mod classical;
#[cfg(feature = "cli")]
pub mod commands;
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
pub mod report;
pub mod rng;
pub mod tensor;
pub mod train;
pub mod weights;

pub use error::{Error, Result};
pub use gpu::{Gpu, GpuOptions};
pub use tensor::{Shape, Tensor};

/// The `wgpu` this engine is built with; a host application must use the same version.
pub use wgpu;
