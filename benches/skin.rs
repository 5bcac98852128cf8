//! Criterion benchmarks of skinning on the CPU and (when an adapter opens) the GPU backend.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use ehm_gpu::backend::{gpu::AdapterRequest, Backend, CpuBackend, GpuBackend, SkinOutput};
use ehm_gpu::model::{synth, Motion};

fn backends() -> Vec<Box<dyn Backend>> {
    let mut v: Vec<Box<dyn Backend>> = vec![Box::new(CpuBackend::new())];
    match AdapterRequest::from_env(true).and_then(|r| GpuBackend::new(&r)) {
        Ok(g) => v.push(Box::new(g)),
        Err(e) => eprintln!("GPU benchmarks not run: {e}"),
    }
    v
}

fn skin(c: &mut Criterion) {
    let model = synth::model(0);
    let mut g = c.benchmark_group("skin");
    g.sample_size(10);
    for b in backends() {
        let frames = if b.is_gpu() { 512 } else { 256 };
        let motion = Motion::random(frames, 1, 1.0);
        g.throughput(Throughput::Elements(frames as u64));
        g.bench_function(
            format!("full mesh/{}", if b.is_gpu() { "gpu" } else { "cpu" }),
            |bench| bench.iter(|| b.skin(&model, &motion, SkinOutput::Discard).unwrap()),
        );
        let motion = Motion::random(4 * frames, 2, 1.0);
        g.throughput(Throughput::Elements(4 * frames as u64));
        g.bench_function(
            format!("joints only/{}", if b.is_gpu() { "gpu" } else { "cpu" }),
            |bench| bench.iter(|| b.skin(&model, &motion, SkinOutput::Joints).unwrap()),
        );
    }
    g.finish();
}

criterion_group!(benches, skin);
criterion_main!(benches);
