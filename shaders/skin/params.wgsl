// Uniform parameters shared by the skinning kernels (padded to 32 bytes; mirrors SkinParams in Rust).
struct SkinParams {
    // Frames in this chunk.
    frames: u32,
    // Vertices of the model.
    vertices: u32,
    // Columns of the blend matrix (vertices * 3).
    cols: u32,
    // Rows of the blend matrix (NUM_BLEND).
    k: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
}
