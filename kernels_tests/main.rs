//! Kernel tests: every kernel against an f64 CPU reference on fresh random inputs at
//! awkward sizes, with outputs poisoned (NaN) so unwritten elements fail, and gradient checks.
//! One binary, one GPU (see common/mod.rs).

mod common;

mod adam;
mod batchnorm;
mod classical;
mod cli;
mod colmap;
mod conv;
mod data;
mod device_check;
mod elementwise;
mod embedding;
mod fixtures;
mod freeze;
mod fuzz_corpus;
mod head_fit;
mod layout;
mod loss;
mod matmul;
mod matmul_stats;
mod memory;
mod mlp;
mod model;
mod norm;
mod odometry;
mod pool;
mod reduce;
mod runtime;
mod shaders;
mod squeeze_excite;
mod style_net;
mod style_ops;
mod styles;
mod stylize;
mod synth;
mod train;
mod weights;
mod wise;
