//! The vocabulary of the typed kernel registry: a [`ShaderFamily`] is one WGSL file with its
//! `Params` layout and its override constants; a [`KernelSpec`] is one entry point of a
//! family with its storage-binding table. `ops::registry` lists every family and kernel once,
//! and a test checks each against its WGSL with naga (bindings, override names and types,
//! `Params` fields), so a typo fails the tests instead of one run-time path.

use std::marker::PhantomData;

/// How a storage binding is accessed by the shader.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Access {
    /// `var<storage, read>`
    Read,
    /// `var<storage, read_write>`
    ReadWrite,
    /// `texture_2d<f32>` read with `textureLoad` (a host's rendered frame).
    Texture,
    /// A storage-buffer range the dispatch mirrors into a `texture_storage_2d<rgba32float,
    /// read>` (see `gpu::texels`): the caller binds the buffer, the shader reads texels.
    Texels,
}

/// The scalar type of a `Params` field or an override constant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Scalar {
    U32,
    I32,
    F32,
    Bool,
}

/// One field of a family's `Params` struct as the Rust mirror lays it out.
#[derive(Clone, Copy, Debug)]
pub struct ParamField {
    pub name: &'static str,
    pub scalar: Scalar,
    /// Elements: 1 for a scalar, N for `[T; N]` (padding).
    pub count: usize,
    pub offset: usize,
}

impl ParamField {
    /// Padding fields (`_pad…`) are checked only through the struct's size.
    pub fn is_padding(&self) -> bool {
        self.name.starts_with('_')
    }
}

/// Rust types allowed in a `Params` struct.
pub trait ParamScalar {
    const SCALAR: Scalar;
    const COUNT: usize;
}
impl ParamScalar for u32 {
    const SCALAR: Scalar = Scalar::U32;
    const COUNT: usize = 1;
}
impl ParamScalar for i32 {
    const SCALAR: Scalar = Scalar::I32;
    const COUNT: usize = 1;
}
impl ParamScalar for f32 {
    const SCALAR: Scalar = Scalar::F32;
    const COUNT: usize = 1;
}
impl<T: ParamScalar, const N: usize> ParamScalar for [T; N] {
    const SCALAR: Scalar = T::SCALAR;
    const COUNT: usize = N * T::COUNT;
}

/// A family's `Params` uniform: its Rust layout, for the registry and for dispatch checks.
pub trait KernelParams: bytemuck::Pod {
    const FIELDS: &'static [ParamField];
}

/// Defines a family's `Params` struct (`#[repr(C)]`, Pod) together with its field table, so
/// the mirror of the WGSL struct is written once and checked field by field.
#[macro_export]
macro_rules! kernel_params {
    ($(#[$meta:meta])* pub struct $name:ident { $(pub $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
        pub struct $name { $(pub $field: $ty),* }

        impl $crate::gpu::KernelParams for $name {
            const FIELDS: &'static [$crate::gpu::ParamField] = &[$(
                $crate::gpu::ParamField {
                    name: stringify!($field),
                    scalar: <$ty as $crate::gpu::ParamScalar>::SCALAR,
                    count: <$ty as $crate::gpu::ParamScalar>::COUNT,
                    offset: std::mem::offset_of!($name, $field),
                }
            ),*];
        }
    };
}

/// An override constant as declared by a family: name and type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OverrideDecl {
    pub name: &'static str,
    pub scalar: Scalar,
}

/// A typed handle on one override constant; call sites set values through it, never by
/// spelling the name.
#[derive(Clone, Copy, Debug)]
pub struct Override<T> {
    pub decl: OverrideDecl,
    _type: PhantomData<fn() -> T>,
}

/// A value for one override constant, as the pipeline cache takes it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OverrideValue {
    pub name: &'static str,
    pub value: f64,
}

impl Override<u32> {
    pub const fn new(name: &'static str) -> Self {
        Override { decl: OverrideDecl { name, scalar: Scalar::U32 }, _type: PhantomData }
    }
    pub fn set(&self, value: impl Into<OverrideCount>) -> OverrideValue {
        let OverrideCount(value) = value.into();
        debug_assert!(value <= u32::MAX as u64, "{} = {value} does not fit u32", self.decl.name);
        OverrideValue { name: self.decl.name, value: value as f64 }
    }
}

/// A count or size given to a `u32` override (from `usize` or `u32`).
#[derive(Clone, Copy, Debug)]
pub struct OverrideCount(u64);
impl From<usize> for OverrideCount {
    fn from(v: usize) -> Self {
        OverrideCount(v as u64)
    }
}
impl From<u32> for OverrideCount {
    fn from(v: u32) -> Self {
        OverrideCount(v as u64)
    }
}

impl Override<bool> {
    pub const fn new(name: &'static str) -> Self {
        Override { decl: OverrideDecl { name, scalar: Scalar::Bool }, _type: PhantomData }
    }
    pub fn set(&self, value: bool) -> OverrideValue {
        OverrideValue { name: self.decl.name, value: value as u32 as f64 }
    }
}

/// The workgroup size, an override of (nearly) every family.
pub const WG: Override<u32> = Override::<u32>::new("WG");

/// One WGSL file: its source, the layout of its `Params` uniform and its override constants.
#[derive(Debug)]
pub struct ShaderFamily {
    /// The shader file's stem, e.g. `"elementwise"`.
    pub name: &'static str,
    /// WGSL source (embedded with `include_str!`).
    pub source: &'static str,
    pub params: &'static [ParamField],
    pub params_size: usize,
    pub overrides: &'static [OverrideDecl],
}

impl ShaderFamily {
    pub fn declares(&self, name: &str) -> bool {
        self.overrides.iter().any(|o| o.name == name)
    }
}

/// Builds a [`ShaderFamily`] from its source, its `Params` type and its overrides.
#[macro_export]
macro_rules! shader_family {
    ($name:literal, $source:expr, $params:ty, [$($ov:expr),* $(,)?]) => {
        $crate::gpu::ShaderFamily {
            name: $name,
            source: $source,
            params: <$params as $crate::gpu::KernelParams>::FIELDS,
            params_size: std::mem::size_of::<$params>(),
            overrides: &[$($ov.decl),*],
        }
    };
}

/// One compute entry point of one shader family. Binding 0 is always the family's `Params`
/// uniform; bindings 1.. are `storage`, in order.
#[derive(Clone, Copy, Debug)]
pub struct KernelSpec {
    pub family: &'static ShaderFamily,
    /// Entry point name, e.g. `"relu_forward"`.
    pub entry: &'static str,
    pub storage: &'static [Access],
}

impl KernelSpec {
    pub const fn new(family: &'static ShaderFamily, entry: &'static str, storage: &'static [Access]) -> KernelSpec {
        KernelSpec { family, entry, storage }
    }
}
