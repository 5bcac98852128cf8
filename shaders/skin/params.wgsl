// Shared definitions of the skinning kernels: SkinParams, NUM_BLEND and FRAME_STRIDE come from the
// generated gen/skin.wgsl (backend/gpu/skin.rs).
// #include gen/skin.wgsl
