// Shared helpers for every kernel.

// The linear index of a workgroup in a 2-D dispatch grid (dispatches are split over x and y so that
// no dimension exceeds 65535 workgroups).
fn group_index(wg: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wg.x + wg.y * nwg.x;
}
