//! Data on the CPU: Cambridge Landmarks scenes, RPNet-style pairs, images (decode, resize,
//! normalise, cache), the built-in synthetic scene, and COLMAP import. No wgpu here.

pub mod cambridge;
pub mod colmap;
pub mod dataset;
pub mod images;
pub mod pairs;
pub mod synth;
