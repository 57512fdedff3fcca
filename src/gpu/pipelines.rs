//! The pipeline cache: each (kernel, override values) pair is compiled once, with an
//! explicit bind-group layout built from the kernel's binding table (see `kernels.rs`).

use std::collections::HashMap;
use std::sync::Arc;

use super::kernels::{Access, KernelSpec, OverrideValue};
use crate::error::{Error, Result};

/// Cache key: family, entry point and override constants (name, value bits).
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct PipelineKey {
    family: &'static str,
    entry: &'static str,
    overrides: Vec<(&'static str, u64)>,
}

/// A compiled pipeline with its bind-group layout.
pub(crate) struct CachedPipeline {
    pub(crate) pipeline: wgpu::ComputePipeline,
    pub(crate) layout: wgpu::BindGroupLayout,
}

#[derive(Default)]
pub(crate) struct PipelineCache {
    modules: HashMap<&'static str, wgpu::ShaderModule>,
    pipelines: HashMap<PipelineKey, Arc<CachedPipeline>>,
    /// How many pipelines were compiled (a test proves each is built once).
    pub(crate) compiled: u64,
}

/// Pops an error scope; a captured wgpu error becomes `Error::Wgpu` with `context`.
pub(crate) fn pop_scope(scope: wgpu::ErrorScopeGuard, context: impl FnOnce() -> String) -> Result<()> {
    match pollster::block_on(scope.pop()) {
        None => Ok(()),
        Some(e) => Err(Error::Wgpu { context: context(), message: e.to_string() }),
    }
}

impl PipelineCache {
    pub(crate) fn get(
        &mut self,
        device: &wgpu::Device,
        spec: &KernelSpec,
        overrides: &[OverrideValue],
    ) -> Result<Arc<CachedPipeline>> {
        let family = spec.family;
        let key = PipelineKey {
            family: family.name,
            entry: spec.entry,
            overrides: overrides.iter().map(|o| (o.name, o.value.to_bits())).collect(),
        };
        if let Some(p) = self.pipelines.get(&key) {
            return Ok(p.clone());
        }
        if let Some(o) = overrides.iter().find(|o| !family.declares(o.name)) {
            return Err(Error::InvalidArgument(format!(
                "{}::{}: override {} is not declared by the {} family",
                family.name, spec.entry, o.name, family.name
            )));
        }
        let constants: Vec<(&str, f64)> = overrides.iter().map(|o| (o.name, o.value)).collect();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self.modules.entry(family.name).or_insert_with(|| {
            let desc = wgpu::ShaderModuleDescriptor {
                label: Some(family.name),
                source: wgpu::ShaderSource::Wgsl(family.source.into()),
            };
            // SAFETY: force_loop_bounding may be off only for shaders without infinite loops.
            // These are the project's own WGSL (`shaders/`, embedded at build time), in which
            // every loop is a `for` over a counter bounded by a uniform or override value.
            // Bounds checks and the other runtime checks stay on.
            unsafe { device.create_shader_module_trusted(desc, runtime_checks()) }
        });
        let mut entries = vec![wgpu::BindGroupLayoutEntry {
            binding: 0,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        }];
        for (i, access) in spec.storage.iter().enumerate() {
            let ty = match access {
                Access::Texture => wgpu::BindingType::Texture {
                    // Unfilterable: textureLoad only, which every float format supports.
                    sample_type: wgpu::TextureSampleType::Float { filterable: false },
                    view_dimension: wgpu::TextureViewDimension::D2,
                    multisampled: false,
                },
                Access::Texels => wgpu::BindingType::StorageTexture {
                    access: wgpu::StorageTextureAccess::ReadOnly,
                    format: super::texels::FORMAT,
                    view_dimension: wgpu::TextureViewDimension::D2,
                },
                _ => wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Storage { read_only: *access == Access::Read },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
            };
            entries.push(wgpu::BindGroupLayoutEntry {
                binding: i as u32 + 1,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty,
                count: None,
            });
        }
        let layout = device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(spec.entry), entries: &entries });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(spec.entry),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(spec.entry),
            layout: Some(&pipeline_layout),
            module,
            entry_point: Some(spec.entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: &constants,
                // Kernels initialise the workgroup memory they read.
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        pop_scope(scope, || format!("building pipeline {}::{} {:?}", family.name, spec.entry, constants))?;
        self.compiled += 1;
        let cached = Arc::new(CachedPipeline { pipeline, layout });
        self.pipelines.insert(key, cached.clone());
        Ok(cached)
    }
}

/// The runtime checks kernels are compiled with: all of wgpu's except the loop bound naga
/// adds to every loop. On lavapipe that bound (a counter carried by each loop and a break
/// on it) keeps LLVM from unrolling the constant-bound loops and adds a masked write per
/// iteration: the vec4 GEMM ran 1.5× slower with it (docs/PERFORMANCE.md, seventh round).
fn runtime_checks() -> wgpu::ShaderRuntimeChecks {
    wgpu::ShaderRuntimeChecks { force_loop_bounding: false, ..wgpu::ShaderRuntimeChecks::checked() }
}
