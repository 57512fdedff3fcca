//! Headless adapter selection and device creation with the adapter's own limits.

use crate::error::{Error, Result};

/// Environment variable that picks an adapter by a substring of its name (CI and the CLI).
pub const ADAPTER_ENV: &str = "RELMOBNET_ADAPTER";

/// Environment variable with which the command line caps the memory a run may use (bytes, or
/// with a K/M/G suffix), for shared machines (`GpuOptions::from_env` reads it into
/// `GpuOptions::memory_limit`); without it the host's available memory is the cap on CPU adapters.
pub const MEMORY_LIMIT_ENV: &str = "RELMOBNET_MEMORY_LIMIT";

/// How to install a software adapter when none is found.
pub const INSTALL_HINT: &str = "No GPU adapter found. On Debian or Ubuntu install Mesa's software Vulkan driver \
(lavapipe): `bash scripts/install_lavapipe.sh` (on Debian 12 it adds bookworm-backports and runs \
`apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1`; elsewhere \
`apt-get install mesa-vulkan-drivers libvulkan1`).";

/// Options for opening a device.
#[derive(Clone, Debug, Default)]
pub struct GpuOptions {
    /// Choose the adapter whose name contains this substring (case-insensitive).
    /// `None` falls back to `RELMOBNET_ADAPTER`, then to the preference order
    /// discrete GPU, integrated GPU, virtual GPU, software (CPU) adapter.
    pub adapter_name: Option<String>,
    /// Request `wgpu::Limits::default()` and no optional features instead of the adapter's
    /// own limits: what a browser or a conservative GPU would offer (portability testing).
    pub portable_limits: bool,
    /// Read large operands through texel mirrors (`gpu::texels`). `None`: on for CPU
    /// adapters that support them, off elsewhere.
    pub texels: Option<bool>,
    /// The memory a training run on this device may use, in bytes (checked before it starts:
    /// `memory::memory_budget`). `None`: the host's available memory on a CPU adapter, no
    /// check on a GPU (which reports running out as an error).
    pub memory_limit: Option<u64>,
}

impl GpuOptions {
    /// The command line's options: the adapter it names (else `RELMOBNET_ADAPTER`, read when
    /// the adapter is chosen), and the two tuning variables a user can set for any command,
    /// `RELMOBNET_TEXELS` (`0` or `1`) and `RELMOBNET_MEMORY_LIMIT` (bytes, or with a K/M/G
    /// suffix). The library reads them nowhere else: an embedding application sets the fields.
    pub fn from_env(adapter_name: Option<String>) -> Result<GpuOptions> {
        let var = |name: &str| std::env::var(name).ok().filter(|v| !v.trim().is_empty());
        let texels = match var(super::texels::TEXELS_ENV).as_deref().map(str::trim) {
            None => None,
            Some("0") => Some(false),
            Some("1") => Some(true),
            Some(v) => {
                return Err(Error::InvalidArgument(format!("{}={v:?}: expected 0 or 1", super::texels::TEXELS_ENV)))
            }
        };
        let memory_limit = match var(MEMORY_LIMIT_ENV) {
            None => None,
            Some(v) => Some(parse_bytes(&v).ok_or_else(|| {
                Error::InvalidArgument(format!("{}={v:?}: expected bytes, e.g. 6000000000 or 6G", MEMORY_LIMIT_ENV))
            })?),
        };
        Ok(GpuOptions { adapter_name, portable_limits: false, texels, memory_limit })
    }
}

fn preference(device_type: wgpu::DeviceType) -> u8 {
    match device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

/// Picks an adapter headlessly: by name when asked, else by device-type preference.
pub(crate) fn select_adapter(instance: &wgpu::Instance, options: &GpuOptions) -> Result<wgpu::Adapter> {
    let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
    let wanted = options.adapter_name.clone().or_else(|| std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty()));
    if adapters.is_empty() {
        return Err(Error::NoAdapter(INSTALL_HINT.to_string()));
    }
    if let Some(wanted) = wanted {
        let needle = wanted.to_lowercase();
        let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
        return adapters.into_iter().find(|a| a.get_info().name.to_lowercase().contains(&needle)).ok_or_else(|| {
            Error::NoAdapter(format!(
                "no adapter name contains {wanted:?} (from --adapter or {ADAPTER_ENV}); available: {}",
                names.join(", ")
            ))
        });
    }
    let mut adapters = adapters;
    adapters.sort_by_key(|a| {
        let info = a.get_info();
        // Vulkan first where a device has several backends: it is the best-tested path.
        let backend_rank = if info.backend == wgpu::Backend::Vulkan { 0 } else { 1 };
        (preference(info.device_type), backend_rank)
    });
    Ok(adapters.remove(0))
}

/// The features the engine uses when the adapter offers them.
pub(crate) fn wanted_features(adapter: &wgpu::Adapter, portable: bool) -> wgpu::Features {
    if portable {
        return wgpu::Features::empty();
    }
    let optional = wgpu::Features::SUBGROUP | wgpu::Features::TIMESTAMP_QUERY;
    adapter.features() & optional
}

/// The limits to request: the adapter's own, or WebGPU's defaults in portable mode.
pub(crate) fn wanted_limits(adapter: &wgpu::Adapter, portable: bool) -> wgpu::Limits {
    if portable {
        wgpu::Limits::default()
    } else {
        adapter.limits()
    }
}

/// What `relmobnet adapters` reports of one adapter.
#[derive(Clone, Debug, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    /// A CPU (software) adapter such as lavapipe: real GPUs are the others.
    pub software: bool,
}

/// Every adapter wgpu finds, in the order `select_adapter` prefers them.
pub fn list_adapters() -> Vec<AdapterSummary> {
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
    let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
    adapters.sort_by_key(|a| preference(a.get_info().device_type));
    adapters
        .iter()
        .map(|a| {
            let info = a.get_info();
            AdapterSummary {
                name: info.name,
                backend: format!("{:?}", info.backend),
                device_type: format!("{:?}", info.device_type),
                driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
                software: info.device_type == wgpu::DeviceType::Cpu,
            }
        })
        .collect()
}

/// Parses "123", "512K", "8G" (binary units).
pub fn parse_bytes(text: &str) -> Option<u64> {
    let t = text.trim();
    let (digits, unit) = match t.char_indices().find(|(_, c)| !c.is_ascii_digit()) {
        Some((i, _)) => (&t[..i], t[i..].trim()),
        None => (t, ""),
    };
    let n: u64 = digits.parse().ok()?;
    let shift = match unit.to_ascii_uppercase().trim_end_matches(['B', 'I']) {
        "" => 0,
        "K" => 10,
        "M" => 20,
        "G" => 30,
        "T" => 40,
        _ => return None,
    };
    n.checked_mul(1u64 << shift)
}
