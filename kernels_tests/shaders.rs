//! The kernel registry against the WGSL, with naga: every file in `shaders/` is a registered
//! family and validates; each family's `Params` matches its Rust mirror field by field and its
//! override constants match the declared names and types; each registered kernel's entry
//! point exists, every compute entry point is registered, and the bindings an entry point
//! uses are in its table with the declared kind (uniform Params at 0, storage with the
//! declared access at 1..), the table ending at the last one used.

use std::collections::BTreeSet;

use naga::{AddressSpace, ScalarKind, StorageAccess, TypeInner};
use relmobnet::gpu::{Access, KernelSpec, ParamField, Scalar, ShaderFamily};
use relmobnet::ops::registry::{FAMILIES, KERNELS};

fn parse(family: &ShaderFamily) -> (naga::Module, naga::valid::ModuleInfo) {
    let module = naga::front::wgsl::parse_str(family.source)
        .unwrap_or_else(|e| panic!("{}.wgsl: {}", family.name, e.emit_to_string(family.source)));
    let info = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all())
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}.wgsl: {}", family.name, e.emit_to_string(family.source)));
    (module, info)
}

fn scalar_of(module: &naga::Module, ty: naga::Handle<naga::Type>) -> Option<(Scalar, usize)> {
    let of = |s: naga::Scalar| match (s.kind, s.width) {
        (ScalarKind::Uint, 4) => Some(Scalar::U32),
        (ScalarKind::Sint, 4) => Some(Scalar::I32),
        (ScalarKind::Float, 4) => Some(Scalar::F32),
        (ScalarKind::Bool, _) => Some(Scalar::Bool),
        _ => None,
    };
    match &module.types[ty].inner {
        TypeInner::Scalar(s) => Some((of(*s)?, 1)),
        TypeInner::Vector { size, scalar } => Some((of(*scalar)?, *size as usize)),
        TypeInner::Array { base, size: naga::ArraySize::Constant(n), .. } => {
            let (s, c) = scalar_of(module, *base)?;
            Some((s, c * n.get() as usize))
        }
        _ => None,
    }
}

/// The WGSL `Params` members as (name, scalar, count, offset).
fn wgsl_params(family: &ShaderFamily, module: &naga::Module) -> (Vec<ParamField>, usize) {
    let (_, ty) = module
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some("Params"))
        .unwrap_or_else(|| panic!("{}.wgsl has no struct Params", family.name));
    let TypeInner::Struct { members, span } = &ty.inner else { panic!("{}: Params is not a struct", family.name) };
    let fields = members
        .iter()
        .map(|m| {
            let name: &'static str = Box::leak(m.name.clone().unwrap_or_default().into_boxed_str());
            let (scalar, count) = scalar_of(module, m.ty)
                .unwrap_or_else(|| panic!("{}: Params.{name} has a type this test does not know", family.name));
            ParamField { name, scalar, count, offset: m.offset as usize }
        })
        .collect();
    (fields, *span as usize)
}

/// Params field by field: the same named (non-padding) fields at the same offsets with the
/// same types, and the same size (padding included), a multiple of 16 bytes.
fn check_params(family: &ShaderFamily, module: &naga::Module) -> Vec<String> {
    let (wgsl, span) = wgsl_params(family, module);
    let key = |f: &ParamField| (f.name, f.scalar, f.count, f.offset);
    let ours: Vec<_> = family.params.iter().filter(|f| !f.is_padding()).map(key).collect();
    let theirs: Vec<_> = wgsl.iter().filter(|f| !f.is_padding()).map(key).collect();
    let mut problems = Vec::new();
    if ours != theirs {
        problems.push(format!("{}: Params fields differ\n  Rust: {ours:?}\n  WGSL: {theirs:?}", family.name));
    }
    if span != family.params_size || span % 16 != 0 {
        problems.push(format!(
            "{}: Params is {span} bytes in WGSL, {} in Rust (must agree, multiple of 16)",
            family.name, family.params_size
        ));
    }
    problems
}

fn check_overrides(family: &ShaderFamily, module: &naga::Module) -> Vec<String> {
    let wgsl: BTreeSet<(String, Scalar)> = module
        .overrides
        .iter()
        .map(|(_, o)| {
            let name = o.name.clone().unwrap_or_default();
            let (scalar, _) = scalar_of(module, o.ty).unwrap_or_else(|| panic!("{}: override {name}", family.name));
            (name, scalar)
        })
        .collect();
    let ours: BTreeSet<(String, Scalar)> = family.overrides.iter().map(|o| (o.name.to_string(), o.scalar)).collect();
    if wgsl == ours {
        Vec::new()
    } else {
        vec![format!("{}: overrides differ\n  Rust: {ours:?}\n  WGSL: {wgsl:?}", family.name)]
    }
}

/// The bindings the entry point uses, against its table.
fn check_kernel(spec: &KernelSpec, module: &naga::Module, info: &naga::valid::ModuleInfo) -> Vec<String> {
    let name = format!("{}::{}", spec.family.name, spec.entry);
    let Some(index) = module.entry_points.iter().position(|e| e.name == spec.entry) else {
        return vec![format!("{name}: no such entry point")];
    };
    let uses = info.get_entry_point(index);
    let mut used = BTreeSet::new();
    let mut problems = Vec::new();
    for (handle, var) in module.global_variables.iter() {
        let Some(binding) = &var.binding else { continue };
        if uses[handle].is_empty() {
            continue;
        }
        used.insert(binding.binding);
        if binding.group != 0 {
            problems.push(format!("{name}: binding in group {}", binding.group));
            continue;
        }
        let expected = match binding.binding {
            0 => Some("uniform Params"),
            b => spec.storage.get(b as usize - 1).map(|a| match a {
                Access::Read => "storage, read",
                Access::ReadWrite => "storage, read_write",
                Access::Texture => "texture_2d<f32>",
                Access::Texels => "texture_storage_2d<rgba32float, read>",
            }),
        };
        let actual = match (var.space, &module.types[var.ty].inner) {
            (AddressSpace::Uniform, _) if module.types[var.ty].name.as_deref() == Some("Params") => "uniform Params",
            (AddressSpace::Storage { access }, _) if access == StorageAccess::LOAD => "storage, read",
            (AddressSpace::Storage { access }, _) if access.contains(StorageAccess::STORE) => "storage, read_write",
            (
                AddressSpace::Handle,
                TypeInner::Image {
                    class:
                        naga::ImageClass::Storage { format: naga::StorageFormat::Rgba32Float, access: StorageAccess::LOAD },
                    dim: naga::ImageDimension::D2,
                    arrayed: false,
                },
            ) => "texture_storage_2d<rgba32float, read>",
            (AddressSpace::Handle, TypeInner::Image { .. }) => "texture_2d<f32>",
            _ => "something else",
        };
        if expected != Some(actual) {
            problems
                .push(format!("{name}: binding {} is {actual} in WGSL, {expected:?} in the table", binding.binding));
        }
    }
    // Every used binding must be in the table, and the table must end at the last used one.
    // A slot inside the table may go unused (gemm_nt_dot ignores the bias its launcher binds).
    let used_storage: BTreeSet<u32> = used.iter().copied().filter(|&b| b > 0).collect();
    if used_storage.last().copied().unwrap_or(0) != spec.storage.len() as u32 {
        problems.push(format!(
            "{name}: uses storage bindings {used_storage:?}, the table declares 1..={}",
            spec.storage.len()
        ));
    }
    problems
}

/// The WGSL files of a family: `shaders/NAME.wgsl`, or every file of `shaders/NAME/` (a family
/// split by job), by path.
fn family_files(dir: &std::path::Path, name: &str) -> Vec<(String, String)> {
    let single = dir.join(format!("{name}.wgsl"));
    if single.is_file() {
        return vec![(format!("shaders/{name}.wgsl"), std::fs::read_to_string(single).unwrap())];
    }
    let mut files: Vec<(String, String)> = std::fs::read_dir(dir.join(name))
        .unwrap_or_else(|e| panic!("{name}: neither shaders/{name}.wgsl nor shaders/{name}/: {e}"))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "wgsl"))
        .map(|p| {
            (
                format!("shaders/{name}/{}", p.file_name().unwrap().to_string_lossy()),
                std::fs::read_to_string(&p).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

#[test]
fn every_shader_file_is_a_registered_family() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    // A family is a file shaders/NAME.wgsl or a folder shaders/NAME/ of files; lib/ holds snippets.
    let on_disk: BTreeSet<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            match e.path().is_dir() {
                true => (name != "lib").then_some(name),
                false => name.strip_suffix(".wgsl").map(str::to_string),
            }
        })
        .collect();
    let registered: BTreeSet<String> = FAMILIES.iter().map(|f| f.name.to_string()).collect();
    assert_eq!(on_disk, registered, "shaders/ and ops::registry::FAMILIES must list the same families");
    // A family's source is its file (or its folder's files, each once, in the order its launcher
    // lists them), then any of the snippets in shaders/lib/ it appends.
    let snippets: Vec<String> = std::fs::read_dir(dir.join("lib"))
        .unwrap()
        .map(|e| std::fs::read_to_string(e.unwrap().path()).unwrap())
        .collect();
    let mut appended = vec![0; snippets.len()];
    for f in FAMILIES {
        let mut own = family_files(&dir, f.name);
        let mut rest = f.source;
        while !own.is_empty() {
            let i = own.iter().position(|(_, text)| rest.starts_with(text.as_str())).unwrap_or_else(|| {
                let left: Vec<&str> = own.iter().map(|(path, _)| path.as_str()).collect();
                panic!("{}: the embedded source does not go on with one of {left:?}", f.name)
            });
            rest = &rest[own.remove(i).1.len()..];
        }
        while !rest.is_empty() {
            let i = snippets.iter().position(|s| rest.starts_with(s.as_str())).unwrap_or_else(|| {
                panic!("{}: the embedded source goes on past its own files with no snippet of shaders/lib/", f.name)
            });
            rest = &rest[snippets[i].len()..];
            appended[i] += 1;
        }
    }
    assert!(appended.iter().all(|&n| n > 0), "every snippet in shaders/lib/ is appended by a family: {appended:?}");
}

#[test]
fn every_family_and_kernel_agrees_with_its_wgsl() {
    let mut problems = Vec::new();
    for family in FAMILIES {
        let (module, info) = parse(family);
        problems.extend(check_params(family, &module));
        problems.extend(check_overrides(family, &module));
        let entries: BTreeSet<&str> = module
            .entry_points
            .iter()
            .filter(|e| e.stage == naga::ShaderStage::Compute)
            .map(|e| e.name.as_str())
            .collect();
        let registered: BTreeSet<&str> =
            KERNELS.iter().filter(|k| std::ptr::eq(k.family, *family)).map(|k| k.entry).collect();
        if entries != registered {
            problems.push(format!("{}: entry points {entries:?}, registered {registered:?}", family.name));
        }
        for spec in KERNELS.iter().filter(|k| std::ptr::eq(k.family, *family)) {
            problems.extend(check_kernel(spec, &module, &info));
        }
    }
    for spec in KERNELS {
        if !FAMILIES.iter().any(|f| std::ptr::eq(spec.family, *f)) {
            problems.push(format!("{}::{}: its family is not in FAMILIES", spec.family.name, spec.entry));
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

#[test]
fn the_source_tree_keeps_the_house_rules() {
    // tools/check_structure.py: no import circle in src/ but tensor ↔ autograd, no function
    // over 120 lines, no file over 500.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new("python3")
        .arg(root.join("tools/check_structure.py"))
        .output()
        .expect("python3 runs tools/check_structure.py");
    assert!(
        out.status.success(),
        "house rules broken:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn batch_norm_activation_codes_match_the_shader() {
    use relmobnet::ops::batchnorm::FusedActivation;
    let family = &relmobnet::ops::batchnorm::FAMILY;
    let (module, _) = parse(family);
    let value = |name: &str| -> u32 {
        let (_, c) = module
            .constants
            .iter()
            .find(|(_, c)| c.name.as_deref() == Some(name))
            .unwrap_or_else(|| panic!("the batchnorm family has no const {name}"));
        match module.global_expressions[c.init] {
            naga::Expression::Literal(naga::Literal::U32(v)) => v,
            ref other => panic!("{name} is {other:?}, not a u32 literal"),
        }
    };
    for (name, act) in [
        ("ACT_NONE", FusedActivation::None),
        ("ACT_RELU", FusedActivation::Relu),
        ("ACT_HARDSWISH", FusedActivation::Hardswish),
    ] {
        assert_eq!(value(name), act as u32, "{name}");
    }
}
