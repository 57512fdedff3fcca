//! `relmobnet adapters`: the GPU adapters wgpu finds (name, backend, type, driver), preferred first.

use clap::Args;

/// `relmobnet adapters`' options.
#[derive(Args, Clone, Debug)]
pub struct AdaptersArgs {
    /// Print one JSON array.
    #[arg(long)]
    pub json: bool,
}

/// One line per adapter, or one JSON array; an error with the install hint where there is none.
pub fn adapters(a: &AdaptersArgs) -> anyhow::Result<()> {
    let adapters = crate::gpu::list_adapters();
    if a.json {
        println!("{}", serde_json::to_string(&adapters)?);
    } else if adapters.is_empty() {
        anyhow::bail!("{}", crate::gpu::INSTALL_HINT);
    } else {
        for d in &adapters {
            let kind = if d.software { "software" } else { "GPU" };
            println!("{} ({}, {}, {kind}; {})", d.name, d.backend, d.device_type, d.driver);
        }
    }
    Ok(())
}
