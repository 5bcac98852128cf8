// Shared definitions of the triangulation kernels. TriParams, OBS_STRIDE, RESULT_STRIDE and NUM_KP
// come from the generated gen/tri.wgsl (backend/gpu/triangulate.rs).
// #include gen/tri.wgsl

const OBS_UNUSED: f32 = 0.0;
const OBS_OK: f32 = 1.0;
const OBS_BAD: f32 = 2.0;
// A hypothesis slot's last word (HYP_STRIDE words per slot: mask lo, mask hi, cost, this).
const HYP_NONE: u32 = 0u;
const HYP_SOME: u32 = 1u;
