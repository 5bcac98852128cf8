//! One source of truth for what Rust and WGSL share: the structs the kernels read (declared once in
//! Rust with [`shared_struct!`], their WGSL declarations generated from the same field list) and
//! the constants (generated WGSL `const`s from the Rust values). The generated text forms virtual
//! files of the shader library under `gen/` (see [`generated`]); kernels include them like any
//! other file. A test compiles every generated struct with naga and checks its layout (member
//! offsets, size) against Rust's.

use std::fmt::Write;

/// A Rust type with a WGSL spelling.
pub trait WgslType {
    /// The WGSL type.
    fn wgsl() -> String;
}

impl WgslType for u32 {
    fn wgsl() -> String {
        "u32".into()
    }
}

impl WgslType for i32 {
    fn wgsl() -> String {
        "i32".into()
    }
}

impl WgslType for f32 {
    fn wgsl() -> String {
        "f32".into()
    }
}

impl<T: WgslType, const N: usize> WgslType for [T; N] {
    fn wgsl() -> String {
        format!("array<{}, {N}>", T::wgsl())
    }
}

/// Four floats, a WGSL `vec4<f32>` (16-byte aligned there; keep such fields at 16-byte offsets).
#[repr(transparent)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct Vec4(pub [f32; 4]);

impl WgslType for Vec4 {
    fn wgsl() -> String {
        "vec4<f32>".into()
    }
}

/// A struct shared with WGSL.
pub trait Shared: bytemuck::Pod {
    /// Its name in both languages.
    const NAME: &'static str;
    /// Its fields: name, WGSL type, byte offset in Rust.
    fn fields() -> Vec<(&'static str, String, usize)>;
    /// The WGSL declaration.
    fn wgsl() -> String {
        let mut s = format!("struct {} {{\n", Self::NAME);
        for (name, ty, _) in Self::fields() {
            let _ = writeln!(s, "    {name}: {ty},");
        }
        s.push_str("}\n");
        s
    }
}

/// Declares a `#[repr(C)]`, `Pod` struct and its WGSL twin from one field list.
#[macro_export]
macro_rules! shared_struct {
    ($(#[$m:meta])* pub struct $name:ident { $($(#[$fm:meta])* pub $field:ident : $ty:ty),* $(,)? }) => {
        $(#[$m])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
        pub struct $name { $($(#[$fm])* pub $field: $ty),* }

        impl $crate::backend::gpu::shared::Shared for $name {
            const NAME: &'static str = stringify!($name);
            fn fields() -> Vec<(&'static str, String, usize)> {
                vec![$((
                    stringify!($field),
                    <$ty as $crate::backend::gpu::shared::WgslType>::wgsl(),
                    std::mem::offset_of!($name, $field),
                )),*]
            }
        }
    };
}

/// Generated WGSL constants.
#[derive(Default)]
pub struct Consts(String);

impl Consts {
    /// A comment line.
    pub fn comment(&mut self, text: &str) -> &mut Self {
        let _ = writeln!(self.0, "// {text}");
        self
    }

    /// `const NAME: u32 = v;`
    pub fn u(&mut self, name: &str, v: usize) -> &mut Self {
        let v = u32::try_from(v).expect("constant fits u32");
        let _ = writeln!(self.0, "const {name}: u32 = {v}u;");
        self
    }

    /// `const NAME: f32 = v;`
    pub fn f(&mut self, name: &str, v: f64) -> &mut Self {
        let _ = writeln!(self.0, "const {name}: f32 = {v:e};");
        self
    }

    /// `const NAME = array<T, N>(...);` from values already spelt in WGSL.
    pub fn array(&mut self, name: &str, ty: &str, values: &[String]) -> &mut Self {
        let _ = writeln!(
            self.0,
            "const {name} = array<{ty}, {}>({});",
            values.len(),
            values.join(", ")
        );
        self
    }

    /// A `u32` array.
    pub fn u_array(&mut self, name: &str, values: &[usize]) -> &mut Self {
        let v: Vec<String> = values.iter().map(|x| format!("{x}u")).collect();
        self.array(name, "u32", &v)
    }

    /// The declaration of `T`.
    pub fn structure<T: Shared>(&mut self) -> &mut Self {
        self.0.push_str(&T::wgsl());
        self
    }

    /// The text.
    pub fn text(&self) -> &str {
        &self.0
    }
}

/// The generated files of the shader library, by path (`gen/...`).
pub fn generated(path: &str) -> Option<String> {
    let text = match path {
        "gen/smplh.wgsl" => smplh(),
        "gen/camera.wgsl" => {
            let mut c = Consts::default();
            c.comment("Generated from backend/gpu/camera.rs (GpuCamera).");
            c.structure::<super::camera::Cam>();
            c.0
        }
        "gen/skin.wgsl" => super::skin::wgsl(),
        "gen/tri.wgsl" => super::triangulate::wgsl(),
        "gen/fit.wgsl" => super::fit::wgsl(),
        "gen/render.wgsl" => super::render::wgsl(),
        "gen/crop.wgsl" => super::crop::wgsl(),
        _ => return None,
    };
    Some(text)
}

/// Paths of the generated files.
pub const GENERATED: &[&str] = &[
    "gen/smplh.wgsl",
    "gen/camera.wgsl",
    "gen/skin.wgsl",
    "gen/tri.wgsl",
    "gen/fit.wgsl",
    "gen/render.wgsl",
    "gen/crop.wgsl",
];

/// SMPL-H constants: the kinematic tree and the vertex keypoint ids (spec/smplh.md 1.3 and 2).
fn smplh() -> String {
    use crate::model::{
        NUM_BETAS, NUM_JOINTS, NUM_MODEL_JOINTS, NUM_POSE_DIRS, PARENTS, VERTEX_KEYPOINTS,
    };
    let mut c = Consts::default();
    c.comment("Generated from model/skeleton.rs.");
    c.u("NUM_JOINTS", NUM_JOINTS)
        .u("NUM_MODEL_JOINTS", NUM_MODEL_JOINTS)
        .u("NUM_VERTEX_KEYPOINTS", VERTEX_KEYPOINTS.len())
        .u("NUM_POSE_DIRS", NUM_POSE_DIRS)
        .u("NUM_BETAS", NUM_BETAS);
    let parents: Vec<String> = PARENTS.iter().map(|p| p.to_string()).collect();
    c.array("PARENTS", "i32", &parents);
    let ids: Vec<usize> = VERTEX_KEYPOINTS.iter().map(|(_, v)| *v).collect();
    c.u_array("VERTEX_KEYPOINT_IDS", &ids);
    c.0
}

#[cfg(test)]
pub(crate) use tests::{check_storage, check_uniform};

#[cfg(test)]
mod tests {
    use super::*;

    /// The WGSL layout naga computes for `T` against Rust's.
    fn check<T: Shared>(uniform: bool) {
        let space = if uniform { "uniform" } else { "storage, read" };
        let src = format!(
            "{}\n@group(0) @binding(0) var<{space}> x: {};\n@compute @workgroup_size(1) fn main() {{ _ = x; }}\n",
            T::wgsl(),
            T::NAME
        );
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{}: {}", T::NAME, e.emit_to_string(&src)));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {e:?}", T::NAME));
        let (_, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some(T::NAME))
            .expect("the struct");
        let naga::TypeInner::Struct { members, span } = &ty.inner else {
            panic!("{} is not a struct", T::NAME)
        };
        assert_eq!(
            *span as usize,
            std::mem::size_of::<T>(),
            "{}: WGSL size {span} vs Rust {}",
            T::NAME,
            std::mem::size_of::<T>()
        );
        let fields = T::fields();
        assert_eq!(members.len(), fields.len());
        for (m, (name, _, offset)) in members.iter().zip(&fields) {
            assert_eq!(m.name.as_deref(), Some(*name));
            assert_eq!(
                m.offset as usize,
                *offset,
                "{}.{name}: WGSL offset {} vs Rust {offset}",
                T::NAME,
                m.offset
            );
        }
    }

    #[test]
    fn shared_structs_have_the_same_layout_in_wgsl() {
        check::<super::super::camera::Cam>(false);
        check::<super::super::skin::SkinParams>(true);
        check::<super::super::triangulate::TriParams>(true);
        check::<super::super::render::RenderStyle>(true);
        check::<super::super::crop::CropParams>(true);
        check::<super::super::crop::CropJobGpu>(false);
        for p in GENERATED {
            assert!(generated(p).is_some(), "{p}");
        }
    }

    pub(crate) fn check_storage<T: Shared>() {
        check::<T>(false)
    }

    pub(crate) fn check_uniform<T: Shared>() {
        check::<T>(true)
    }
}
