//! Shared helpers: a GPU per test thread, seeded random inputs, closeness checks with the
//! worst element named, and finite differences of f64 references.

#![allow(dead_code)]

use std::cell::{Cell, OnceCell};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, OnceLock};

use relmobnet::rng::Rng;
use relmobnet::{Gpu, Tensor};

/// The test's GPU (outputs poisoned with NaN). Fails with install instructions when no
/// adapter is found.
///
/// The binary opens one device per test thread the harness runs (`RUST_TEST_THREADS`, else
/// the cores) and gives each test thread the device that the fewest running tests hold.
/// Why several: lavapipe compiles a kernel's LLVM code on its device's queue, one at a time,
/// so with one shared device a fresh machine's suite (every pipeline compiled, the shader
/// cache empty) ran on one core; devices compile side by side.
pub fn gpu() -> &'static Gpu {
    if BUFFER_LOADS.get() {
        return buffer_loads_gpu();
    }
    let index = LEASE.with(|lease| lease.get_or_init(DeviceLease::take).0);
    &devices()[index]
}

fn devices() -> &'static [Gpu] {
    static GPUS: OnceLock<Vec<Gpu>> = OnceLock::new();
    GPUS.get_or_init(|| {
        let count = std::env::var("RUST_TEST_THREADS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .clamp(1, MAX_DEVICES);
        let gpus: Vec<Gpu> = (0..count)
            .map(|_| {
                let gpu = Gpu::new()
                    .unwrap_or_else(|e| panic!("cannot open a GPU adapter: {e}\n{}", relmobnet::gpu::INSTALL_HINT));
                gpu.set_poison_outputs(true);
                gpu
            })
            .collect();
        // Written to the raw stderr handle so it shows even though the harness captures output.
        use std::io::Write;
        let _ = writeln!(std::io::stderr(), "kernel tests run on {count} device(s): {}", gpus[0].describe());
        gpus
    })
}

/// At most this many devices, however many test threads.
const MAX_DEVICES: usize = 4;

/// Running tests per device.
static HOLDERS: [AtomicUsize; MAX_DEVICES] = [const { AtomicUsize::new(0) }; MAX_DEVICES];

/// A test thread's hold on one device, released when the thread ends (the harness runs
/// each test on its own thread).
struct DeviceLease(usize);

impl DeviceLease {
    fn take() -> DeviceLease {
        static CHOOSING: Mutex<()> = Mutex::new(());
        let _one_at_a_time = CHOOSING.lock().unwrap_or_else(|e| e.into_inner());
        let count = devices().len();
        let index = (0..count).min_by_key(|&i| HOLDERS[i].load(Ordering::SeqCst)).unwrap_or(0);
        HOLDERS[index].fetch_add(1, Ordering::SeqCst);
        DeviceLease(index)
    }
}

impl Drop for DeviceLease {
    fn drop(&mut self) {
        HOLDERS[self.0].fetch_sub(1, Ordering::SeqCst);
    }
}

thread_local! {
    static BUFFER_LOADS: Cell<bool> = const { Cell::new(false) };
    static LEASE: OnceCell<DeviceLease> = const { OnceCell::new() };
}

/// A second device whose kernels read storage buffers only (texel mirrors off).
fn buffer_loads_gpu() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| {
        let gpu = Gpu::new().unwrap();
        gpu.set_texels(false).unwrap();
        gpu.set_poison_outputs(true);
        gpu
    })
}

/// Runs `f` with `gpu()` (and so `upload`) on a device with texel mirrors off: where the
/// test binary's adapter reads through mirrors by default (a CPU adapter), this covers the
/// storage-buffer twins of those kernels.
pub fn with_buffer_loads<R>(f: impl FnOnce() -> R) -> R {
    BUFFER_LOADS.set(true);
    let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    BUFFER_LOADS.set(false);
    out.unwrap_or_else(|e| std::panic::resume_unwind(e))
}

/// Runs `f` on the test device (texel mirrors where it has them) and again with
/// storage-buffer loads only ([`with_buffer_loads`]).
pub fn on_both_load_paths(mut f: impl FnMut()) {
    f();
    with_buffer_loads(&mut f);
}

/// A fresh seed per run (printed, so a failure can be replayed with RELMOBNET_TEST_SEED).
pub fn rng(test: &str) -> Rng {
    let seed = std::env::var("RELMOBNET_TEST_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    eprintln!("{test}: seed {seed}");
    Rng::new(seed)
}

pub fn upload(data: &[f32], shape: &[usize]) -> Tensor {
    Tensor::from_slice(gpu(), data, shape.to_vec()).unwrap()
}

pub fn f64s(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Asserts that `got` matches `want` within a relative L2 error and a max absolute error,
/// naming the worst element. NaN anywhere fails. The tests draw inputs of unit scale, so
/// the relative error's denominator has a floor of 1e-2·√n: a result that cancels to
/// nearly zero (one element, say, or a batch-norm gradient over two values) is judged by
/// its error against the unit scale rather than by a relative error that means nothing.
pub fn assert_close(what: &str, got: &[f32], want: &[f64], rel_l2: f64, max_abs: f64) {
    assert_eq!(got.len(), want.len(), "{what}: {} values, expected {}", got.len(), want.len());
    let mut err2 = 0.0;
    let mut ref2 = 0.0;
    let mut worst = (0usize, 0.0f64);
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(g.is_finite(), "{what}: element {i} is {g} (expected {w}): unwritten or non-finite");
        let d = (g as f64 - w).abs();
        err2 += d * d;
        ref2 += w * w;
        if d > worst.1 {
            worst = (i, d);
        }
    }
    let floor = 1e-2 * (want.len() as f64).sqrt();
    let rel = err2.sqrt() / ref2.sqrt().max(floor);
    assert!(
        rel <= rel_l2 && worst.1 <= max_abs,
        "{what}: relative L2 error {rel:.3e} (limit {rel_l2:.1e}), max abs error {:.3e} at element {} (got {}, expected {}; limit {max_abs:.1e})",
        worst.1,
        worst.0,
        got[worst.0],
        want[worst.0]
    );
}

/// Central finite differences of a scalar f64 function.
pub fn finite_diff(f: impl Fn(&[f64]) -> f64, x: &[f64], eps: f64) -> Vec<f64> {
    let mut x = x.to_vec();
    (0..x.len())
        .map(|i| {
            let orig = x[i];
            x[i] = orig + eps;
            let up = f(&x);
            x[i] = orig - eps;
            let down = f(&x);
            x[i] = orig;
            (up - down) / (2.0 * eps)
        })
        .collect()
}

/// Asserts two f64 vectors agree (finite differences against analytic references).
pub fn assert_close_f64(what: &str, got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= tol * (1.0 + w.abs()), "{what}: element {i}: {g} vs {w} (tol {tol:.1e})");
    }
}

/// Relative L2 limit for sums of K f32 products of random sign: 2e-6, or 4e-8·K beyond
/// K = 50 (below the worst case K·2⁻²⁴ ≈ 6e-8·K, far above the typical √K growth).
pub fn dot_tolerance(k: usize) -> f64 {
    (4e-8 * k as f64).max(2e-6)
}

fn splitmix64(z: u64) -> u64 {
    let mut z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Element `i` of fixture tensor number `index` in [−1, 1): `uniform` in
/// tools/make_model_fixtures.py, so whole-model fixtures need not store their weights.
pub fn fixture_uniform(index: usize, i: u64) -> f64 {
    let z = splitmix64(i ^ ((index as u64) << 32));
    (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

/// A PyTorch fixture from kernels_tests/fixtures (written by tools/make_fixtures.py).
pub struct Fixture {
    pub name: String,
    tensors: std::collections::HashMap<String, (Vec<usize>, Vec<f32>)>,
    pub metadata: std::collections::HashMap<String, String>,
}

impl Fixture {
    pub fn load(name: &str) -> Fixture {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("kernels_tests/fixtures")
            .join(format!("{name}.safetensors"));
        let bytes = std::fs::read(&path)
            .unwrap_or_else(|e| panic!("{}: {e} (regenerate with tools/make_fixtures.py)", path.display()));
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(k, v)| {
                assert_eq!(v.dtype(), safetensors::Dtype::F32, "{name}/{k}: fixtures are f32");
                (k, (v.shape().to_vec(), bytemuck::pod_collect_to_vec(v.data())))
            })
            .collect();
        Fixture { name: name.to_string(), tensors, metadata: meta.metadata().clone().unwrap_or_default() }
    }

    pub fn values(&self, key: &str) -> &[f32] {
        &self.tensors.get(key).unwrap_or_else(|| panic!("fixture {} has no {key}", self.name)).1
    }

    pub fn shape(&self, key: &str) -> &[usize] {
        &self.tensors.get(key).unwrap_or_else(|| panic!("fixture {} has no {key}", self.name)).0
    }

    pub fn f64(&self, key: &str) -> Vec<f64> {
        f64s(self.values(key))
    }

    /// Uploads one tensor with its shape.
    pub fn tensor(&self, key: &str) -> Tensor {
        upload(self.values(key), self.shape(key))
    }

    pub fn has(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    pub fn keys(&self) -> Vec<&str> {
        self.tensors.keys().map(|k| k.as_str()).collect()
    }
}
