//! Data on the CPU: images (decode, resize, normalise). No wgpu here.

pub mod images;
