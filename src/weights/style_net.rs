//! Fast-neural-style networks from safetensors files (converted from rrmina's or
//! pytorch/examples' checkpoints): the layout from the tensor names, the channel order from the
//! metadata.

use std::path::Path;

use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::{detect_layout, ChannelOrder, TransformerNet, Upsampling};

/// A converted style network: the layout from the file's names, the channel order from its
/// `channel_order` metadata (else the layout's own: BGR for rrmina's, RGB for
/// pytorch/examples'), every tensor checked by name and shape.
pub fn load_style_network(gpu: &Gpu, path: &Path) -> Result<TransformerNet> {
    let bytes = std::fs::read(path).map_err(crate::fs::io_err(path))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| Error::Format {
        path: path.to_path_buf(),
        message: format!("not a valid safetensors file: {e}"),
    })?;
    let upsampling = detect_layout(path, &st.names())?;
    let meta = super::read_metadata(path)?;
    let channel_order = match meta.get("channel_order") {
        Some(v) => ChannelOrder::parse(v).ok_or_else(|| Error::Format {
            path: path.to_path_buf(),
            message: format!("metadata channel_order = {v:?}; expected \"rgb\" or \"bgr\""),
        })?,
        None if upsampling == Upsampling::Transposed => ChannelOrder::Bgr,
        None => ChannelOrder::Rgb,
    };
    let mut net = TransformerNet::new(gpu, upsampling, channel_order)?;
    super::load(gpu, &mut net, path, super::LoadScope::Full)?;
    Ok(net)
}
