//! Criterion benchmarks of the network workloads (`cargo bench -p aim-learn --bench nn`).
//!
//! The same workloads as `aim_learn::bench::nn`, on both engines. Set `RAYON_NUM_THREADS`.

use aim_learn::{CnnConfig, Engine, GridCnn, MlpConfig, PolicyMlp, QMlp, SplitMix64, UniformRng};
use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::time::Duration;

fn uniform(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
    (0..n).map(|_| 2.0 * rng.next_f64() as f32 - 1.0).collect()
}

fn nets(c: &mut Criterion) {
    let mut rng = SplitMix64::new(1);
    let img: Vec<f32> = (0..200 * 147).map(|_| (rng.next_u64() % 11) as f32).collect();
    let labels: Vec<usize> = (0..200).map(|_| (rng.next_u64() % 4) as usize).collect();
    let obs = uniform(&mut rng, 1024 * 259);
    let act = uniform(&mut rng, 1024 * 2);
    let qt = uniform(&mut rng, 1024);
    let w = vec![1.0 / 1024.0; 1024];
    for (engine, tag) in [(Engine::Native, "native"), (Engine::Burn, "burn")] {
        let mut g = c.benchmark_group(tag);
        g.sample_size(20).measurement_time(Duration::from_secs(2)).warm_up_time(Duration::from_millis(500));
        let mut cnn = GridCnn::new(&CnnConfig::new(3, 4).with_engine(engine), 1);
        g.bench_function("cnn_train_b200", |b| b.iter(|| black_box(cnn.bc_step(&img, &labels))));
        g.bench_function("cnn_act_b1", |b| b.iter(|| black_box(cnn.act(black_box(&img[..147])))));
        let mut mlp = PolicyMlp::new(&MlpConfig::new(259, 2).with_engine(engine), 2);
        g.bench_function("mlp_train_b1024", |b| b.iter(|| black_box(mlp.bc_step(&obs, &act))));
        g.bench_function("mlp_act_b1", |b| b.iter(|| black_box(mlp.act(black_box(&obs[..259])))));
        let mut q = QMlp::new(&MlpConfig::new(259, 2).with_engine(engine), 3);
        g.bench_function("qmlp_train_b1024", |b| {
            b.iter(|| black_box(q.q_regression_step(&obs, &act, &qt, &w)))
        });
        g.finish();
    }
}

criterion_group!(benches, nets);
criterion_main!(benches);
