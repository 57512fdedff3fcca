//! safetensors weights in PyTorch's `state_dict` naming: full RelMobNet checkpoints,
//! torchvision MobileNetV3-Large backbones (their `classifier.*` ignored), f16/bf16 files
//! converted on load, every problem of a file reported in one error, and atomic saves.

pub mod pretraining;
mod style_net;

pub use style_net::load_style_network;

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::atomic::Ordering;

use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::nn::{Module, Slot};
use crate::tensor::Tensor;

/// What a checkpoint says about how it was trained (safetensors header metadata).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CheckpointInfo {
    /// Input height the model was trained at.
    pub input_height: Option<usize>,
    /// "1" (first label set: normalised translation) or "2" (metric translation), or "none".
    pub stage: Option<String>,
    /// Label set description, e.g. "unit-translation" or "metric-translation".
    pub label_set: Option<String>,
    /// Units of the translation head, e.g. "m", "unit", "colmap".
    pub translation_units: Option<String>,
    /// Scenes trained on, comma-separated.
    pub scenes: Option<String>,
    /// The engine version that wrote the file.
    pub engine_version: Option<String>,
}

/// Prefix of the optimizer's tensors in a training checkpoint: not model state, so every
/// load passes over them (a training checkpoint evaluates like any other).
pub const OPTIMIZER_PREFIX: &str = "optimizer.";

const KEY_HEIGHT: &str = "relmobnet.input_height";
const KEY_STAGE: &str = "relmobnet.stage";
const KEY_LABELS: &str = "relmobnet.label_set";
const KEY_UNITS: &str = "relmobnet.translation_units";
const KEY_SCENES: &str = "relmobnet.scenes";
const KEY_VERSION: &str = "relmobnet.engine_version";

impl CheckpointInfo {
    pub fn to_metadata(&self) -> HashMap<String, String> {
        let mut m = HashMap::new();
        // safetensors' convention for files PyTorch writes; safetensors.torch reads either way.
        m.insert("format".to_string(), "pt".to_string());
        m.insert(KEY_VERSION.to_string(), env!("CARGO_PKG_VERSION").to_string());
        let mut put = |k: &str, v: &Option<String>| {
            if let Some(v) = v {
                m.insert(k.to_string(), v.clone());
            }
        };
        put(KEY_HEIGHT, &self.input_height.map(|h| h.to_string()));
        put(KEY_STAGE, &self.stage);
        put(KEY_LABELS, &self.label_set);
        put(KEY_UNITS, &self.translation_units);
        put(KEY_SCENES, &self.scenes);
        m
    }

    fn from_metadata(m: &HashMap<String, String>) -> CheckpointInfo {
        let get = |k: &str| m.get(k).cloned();
        CheckpointInfo {
            input_height: get(KEY_HEIGHT).and_then(|h| h.parse().ok()),
            stage: get(KEY_STAGE),
            label_set: get(KEY_LABELS),
            translation_units: get(KEY_UNITS),
            scenes: get(KEY_SCENES),
            engine_version: get(KEY_VERSION),
        }
    }
}

/// Which part of a model a file must provide.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LoadScope {
    /// Every tensor of the model; nothing else in the file.
    Full,
    /// Only `features.*` (a torchvision MobileNetV3-Large state dict); `classifier.*` keys are
    /// ignored, other model tensors keep their initialisation.
    Backbone,
}

/// What a load did.
#[derive(Clone, Debug, Default)]
pub struct LoadReport {
    pub loaded: usize,
    /// Keys present in the file but deliberately ignored (e.g. torchvision's classifier).
    pub ignored: Vec<String>,
    /// Tensors converted from f16 / bf16.
    pub converted: usize,
    pub info: CheckpointInfo,
}

fn format_err(path: &Path, message: impl Into<String>) -> Error {
    Error::Format { path: path.to_path_buf(), message: message.into() }
}

fn f16_to_f32(bits: u16) -> f32 {
    let sign = ((bits >> 15) as u32) << 31;
    let exp = ((bits >> 10) & 0x1f) as u32;
    let frac = (bits & 0x3ff) as u32;
    let out = match exp {
        0 if frac == 0 => sign,
        0 => {
            // Subnormal: renormalise.
            let mut e = 127 - 15 + 1;
            let mut f = frac;
            while f & 0x400 == 0 {
                f <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((f & 0x3ff) << 13)
        }
        0x1f => sign | 0x7f80_0000 | (frac << 13),
        _ => sign | ((exp + 127 - 15) << 23) | (frac << 13),
    };
    f32::from_bits(out)
}

/// Decodes a floating tensor to f32 (f32, f16 or bf16); `None` for other dtypes.
fn to_f32(view: &safetensors::tensor::TensorView<'_>) -> Option<(Vec<f32>, bool)> {
    use safetensors::Dtype;
    let data = view.data();
    match view.dtype() {
        Dtype::F32 => Some((bytemuck::pod_collect_to_vec(data), false)),
        Dtype::F16 => {
            Some((data.chunks_exact(2).map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]]))).collect(), true))
        }
        Dtype::BF16 => Some((
            data.chunks_exact(2).map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16)).collect(),
            true,
        )),
        _ => None,
    }
}

fn read_counter(view: &safetensors::tensor::TensorView<'_>) -> Option<i64> {
    use safetensors::Dtype;
    if view.shape().iter().product::<usize>() != 1 {
        return None;
    }
    let d = view.data();
    match view.dtype() {
        Dtype::I64 => Some(i64::from_le_bytes(d[..8].try_into().ok()?)),
        Dtype::I32 => Some(i32::from_le_bytes(d[..4].try_into().ok()?) as i64),
        Dtype::F32 => Some(f32::from_le_bytes(d[..4].try_into().ok()?) as i64),
        _ => None,
    }
}

/// Reads the checkpoint metadata only.
pub fn read_info(path: &Path) -> Result<CheckpointInfo> {
    Ok(CheckpointInfo::from_metadata(&read_metadata(path)?))
}

/// A safetensors file's header metadata (empty when it has none).
pub fn read_metadata(path: &Path) -> Result<HashMap<String, String>> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| format_err(path, format!("not a safetensors file: {e}")))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// Whether a safetensors file carries RelMobNet's pose heads (`t_head.*`, `q_head.*`): a full
/// model, as opposed to a torchvision backbone.
pub fn has_heads(path: &Path) -> Result<bool> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| format_err(path, format!("not a valid safetensors file: {e}")))?;
    Ok(st.names().iter().any(|n| n.starts_with("t_head.") || n.starts_with("q_head.")))
}

/// Loads a file as training starts from it: a file with heads is a full model and must load
/// as one ([`LoadScope::Full`]); only a backbone file (no heads: torchvision's features)
/// leaves the heads as they are. Returns the report and whether the heads came from the file.
pub fn load_start(gpu: &Gpu, model: &mut dyn Module, path: &Path) -> Result<(LoadReport, bool)> {
    let full = has_heads(path)?;
    let scope = if full { LoadScope::Full } else { LoadScope::Backbone };
    Ok((load(gpu, model, path, scope)?, full))
}

/// What the model expects under one name.
#[derive(Clone, Debug, PartialEq)]
pub enum Expected {
    /// A floating tensor of these dimensions.
    Floats(Vec<usize>),
    /// An integer scalar (`num_batches_tracked`).
    Counter,
}

/// A value read from a file, checked against its [`Expected`].
#[derive(Clone, Debug, PartialEq)]
pub enum Checked {
    Floats(Vec<f32>),
    Counter(i64),
}

/// Checks a safetensors file's `bytes` against the model's `(name, expected)` list, with no
/// device involved (so the check can be fuzzed). Returns one value per expected entry (`None`
/// for an optional one the file lacks) and the report; all problems (missing, unexpected,
/// mis-shaped, wrong dtype) are collected into one error naming `path`.
pub fn check_file(
    path: &Path,
    bytes: &[u8],
    expected: &[(String, Expected)],
    scope: LoadScope,
) -> Result<(Vec<Option<Checked>>, LoadReport)> {
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| format_err(path, format!("not a valid safetensors file: {e}")))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(bytes).map_err(|e| format_err(path, format!("{e}")))?;
    let mut report = LoadReport {
        info: CheckpointInfo::from_metadata(&meta.metadata().clone().unwrap_or_default()),
        ..Default::default()
    };
    let mut file_keys: BTreeMap<String, ()> = st.names().into_iter().map(|n| (n.to_string(), ())).collect();
    let (mut missing, mut wrong, mut values) = (Vec::new(), Vec::new(), Vec::with_capacity(expected.len()));
    for (name, want) in expected {
        let required = scope == LoadScope::Full || name.starts_with("features.");
        let view = match st.tensor(name) {
            Ok(v) => v,
            Err(_) => {
                if required {
                    missing.push(name.clone());
                }
                values.push(None);
                continue;
            }
        };
        file_keys.remove(name);
        let value = match want {
            Expected::Counter => match read_counter(&view) {
                Some(v) if v < 0 => {
                    wrong.push(format!("{name}: {v}, a count cannot be negative"));
                    None
                }
                Some(v) => Some(Checked::Counter(v)),
                None => {
                    wrong.push(format!("{name}: {:?} {:?}, expected an integer scalar", view.dtype(), view.shape()));
                    None
                }
            },
            Expected::Floats(dims) if view.shape() != dims.as_slice() => {
                wrong.push(format!("{name}: shape {:?}, the model expects {dims:?}", view.shape()));
                None
            }
            Expected::Floats(_) => match to_f32(&view) {
                Some((v, _)) if v.iter().any(|x| !x.is_finite()) => {
                    let bad = v.iter().filter(|x| !x.is_finite()).count();
                    wrong.push(format!("{name}: {bad} of {} values are NaN or infinite", v.len()));
                    None
                }
                Some((v, converted)) => {
                    report.converted += converted as usize;
                    Some(Checked::Floats(v))
                }
                None => {
                    wrong.push(format!("{name}: dtype {:?}, expected F32 (or F16/BF16)", view.dtype()));
                    None
                }
            },
        };
        values.push(value);
    }
    let mut unexpected = Vec::new();
    for key in file_keys.into_keys() {
        if key.starts_with(OPTIMIZER_PREFIX) || (scope == LoadScope::Backbone && !key.starts_with("features.")) {
            report.ignored.push(key);
        } else {
            unexpected.push(key);
        }
    }
    if !missing.is_empty() || !unexpected.is_empty() || !wrong.is_empty() {
        let mut msg = String::from("does not fit the model:");
        let mut list = |title: &str, items: &[String]| {
            if !items.is_empty() {
                msg.push_str(&format!("\n  {title} ({}): {}", items.len(), items.join(", ")));
            }
        };
        list("missing", &missing);
        list("unexpected", &unexpected);
        list("mismatched", &wrong);
        return Err(format_err(path, msg));
    }
    Ok((values, report))
}

/// Loads `path` into `model`. All problems (missing, unexpected, mis-shaped, wrong dtype)
/// are collected and reported together; nothing is changed unless the whole file fits.
pub fn load(gpu: &Gpu, model: &mut dyn Module, path: &Path, scope: LoadScope) -> Result<LoadReport> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    let mut slots = Vec::new();
    model.visit("", &mut |name, slot| slots.push((name, slot)));
    let expected: Vec<(String, Expected)> = slots
        .iter()
        .map(|(name, slot)| {
            let want = match slot {
                Slot::Counter(_) => Expected::Counter,
                Slot::Param(t) | Slot::Buffer(t) => Expected::Floats(t.dims().to_vec()),
            };
            (name.clone(), want)
        })
        .collect();
    let (values, mut report) = check_file(path, &bytes, &expected, scope)?;
    for ((_, slot), value) in slots.into_iter().zip(values) {
        let Some(value) = value else { continue };
        match (slot, value) {
            (Slot::Param(t), Checked::Floats(v)) => {
                *t = Tensor::from_slice(gpu, &v, t.shape().clone())?.requires_grad_leaf()
            }
            (Slot::Buffer(t), Checked::Floats(v)) => *t = Tensor::from_slice(gpu, &v, t.shape().clone())?,
            (Slot::Counter(c), Checked::Counter(v)) => c.store(v, Ordering::Relaxed),
            _ => unreachable!("checked values match their slots"),
        }
        report.loaded += 1;
    }
    Ok(report)
}

/// A named tensor for a safetensors file: (name, dtype, shape, little-endian bytes).
pub type NamedBytes = (String, safetensors::Dtype, Vec<usize>, Vec<u8>);

/// The model's state as (name, dtype, shape, little-endian bytes), in `state_dict` order.
pub fn state_bytes(model: &mut dyn Module) -> Result<Vec<NamedBytes>> {
    let mut slots = Vec::new();
    model.visit("", &mut |name, slot| slots.push((name, slot)));
    let mut out = Vec::with_capacity(slots.len());
    for (name, slot) in slots {
        match slot {
            Slot::Param(t) | Slot::Buffer(t) => {
                let v = t.to_vec()?;
                out.push((name, safetensors::Dtype::F32, t.dims().to_vec(), bytemuck::cast_slice(&v).to_vec()));
            }
            // PyTorch stores num_batches_tracked as a 0-dimensional int64 tensor.
            Slot::Counter(c) => {
                out.push((name, safetensors::Dtype::I64, vec![], c.load(Ordering::Relaxed).to_le_bytes().to_vec()))
            }
        }
    }
    Ok(out)
}

/// Serialises named tensors with metadata into safetensors bytes.
pub fn serialize(tensors: &[NamedBytes], metadata: HashMap<String, String>) -> Result<Vec<u8>> {
    let views: Vec<(String, safetensors::tensor::TensorView<'_>)> = tensors
        .iter()
        .map(|(n, d, s, b)| safetensors::tensor::TensorView::new(*d, s.clone(), b).map(|v| (n.clone(), v)))
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| Error::InvalidArgument(format!("serialising a checkpoint: {e}")))?;
    safetensors::serialize(views, Some(metadata))
        .map_err(|e| Error::InvalidArgument(format!("serialising a checkpoint: {e}")))
}

/// Prefix of a backbone's tensors (torchvision's `features.*`).
pub const BACKBONE_PREFIX: &str = "features.";

/// Saves the backbone of `model` (its `features.*` tensors) as [`save_f16`] does: a file
/// `--weights` starts new heads from, as from torchvision's.
pub fn save_backbone_f16(model: &mut dyn Module, path: &Path, metadata: HashMap<String, String>) -> Result<usize> {
    write_f16(model, path, metadata, &|name| name.starts_with(BACKBONE_PREFIX))
}

/// Saves `model` (floats as f16, counters as int64) to `path` atomically with `metadata`
/// (e.g. how it was pretrained). Returns the number of tensors written.
pub fn save_f16(model: &mut dyn Module, path: &Path, metadata: HashMap<String, String>) -> Result<usize> {
    write_f16(model, path, metadata, &|_| true)
}

fn write_f16(
    model: &mut dyn Module,
    path: &Path,
    metadata: HashMap<String, String>,
    keep: &dyn Fn(&str) -> bool,
) -> Result<usize> {
    let tensors: Vec<NamedBytes> = state_bytes(model)?
        .into_iter()
        .filter(|(name, ..)| keep(name))
        .map(|(name, dtype, shape, bytes)| match dtype {
            safetensors::Dtype::F32 => {
                let halves: Vec<u8> = bytes
                    .chunks_exact(4)
                    .flat_map(|c| half::f16::from_f32(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes())
                    .collect();
                (name, safetensors::Dtype::F16, shape, halves)
            }
            _ => (name, dtype, shape, bytes),
        })
        .collect();
    let mut meta = metadata;
    meta.insert("format".into(), "pt".into());
    meta.insert(KEY_VERSION.into(), env!("CARGO_PKG_VERSION").into());
    let n = tensors.len();
    crate::fs::write_atomically(path, &serialize(&tensors, meta)?)?;
    Ok(n)
}

/// Saves `model` to `path` (atomically) with its checkpoint metadata.
pub fn save(model: &mut dyn Module, path: &Path, info: &CheckpointInfo) -> Result<()> {
    save_then(model, path, info, || {})
}

/// [`save`], calling `before_rename` once the temporary file is complete (a crash point).
pub fn save_then(
    model: &mut dyn Module,
    path: &Path,
    info: &CheckpointInfo,
    before_rename: impl FnOnce(),
) -> Result<()> {
    let bytes = serialize(&state_bytes(model)?, info.to_metadata())?;
    crate::fs::write_atomically_then(path, &bytes, before_rename)
}

#[cfg(test)]
mod tests {
    use super::f16_to_f32;

    #[test]
    fn f16_conversion() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert!(f16_to_f32(0x7c00).is_infinite());
        assert_eq!(f16_to_f32(0x8000).to_bits(), 0x8000_0000);
    }
}
