// Test kernel of fit/rule.wgsl (tests/fit_gpu.rs): every state decides on its candidate once.
// #include gen/smplh.wgsl
// #include gen/fit.wgsl
// #include fit/rule.wgsl

@group(0) @binding(0) var<storage, read_write> states: array<LmState>;
@group(0) @binding(1) var<storage, read> stages: array<StageInfo>;
// (states, stages)
@group(0) @binding(2) var<storage, read> counts: array<u32>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) lid: u32) {
    for (var i = lid; i < counts[0]; i += 64u) {
        let s = states[i];
        states[i] = decide(s, stages[s.stage], counts[1]);
    }
}
