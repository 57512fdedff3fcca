//! The command line's subcommands, one file each: its options (clap), its work and its
//! report. `src/bin/relmobnet.rs` only dispatches to them, and the main example runs
//! [`train`]. The whole wing is behind the `cli` feature (on by default): an application that
//! embeds the engine builds it with `default-features = false` and gets no clap.

pub mod adapters;
pub mod bench;
pub mod classical;
pub mod epipolar;
pub mod eval;
pub mod import_colmap;
pub mod odometry;
pub mod predict;
pub mod pretrain;
pub mod stylize;
pub mod synth;
pub mod train;

/// The device a subcommand runs on: its `--adapter`, else the environment's choice and tuning
/// ([`crate::GpuOptions::from_env`]).
pub(crate) fn open_gpu(adapter: &Option<String>) -> crate::Result<crate::Gpu> {
    crate::Gpu::with_options(&crate::GpuOptions::from_env(adapter.clone())?)
}
