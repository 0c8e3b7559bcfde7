//! Network speed benchmark (`aim bench nn`): one training step (forward + backward + Adam) and
//! batch-1 action selection for the paper's networks, medians over timed repetitions.

use crate::nets::{CnnConfig, Engine, GridCnn, MlpConfig, PolicyMlp, QMlp, SplitMix64, UniformRng};
use std::hint::black_box;
use std::time::Instant;

/// One measured workload.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct NnBenchRow {
    /// Workload name (`cnn_train`, `mlp_train`, `qmlp_train`, `cnn_act`, `mlp_act`).
    pub name: String,
    /// Engine that ran it (`native` or `burn`).
    pub engine: String,
    /// Batch size.
    pub batch: usize,
    /// Median seconds per step (training) or per call (acting).
    pub median_s: f64,
    /// Target seconds (from the issue: 1 ms, 12 ms, 12 ms, 30 us, 30 us).
    pub target_s: f64,
    /// Whether `median_s <= target_s`.
    pub meets_target: bool,
    /// Number of timed repetitions.
    pub reps: usize,
    /// Threads of the rayon pool.
    pub threads: usize,
}

fn median_time(warmup: usize, reps: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..warmup {
        f();
    }
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    t[reps / 2]
}

fn uniform(rng: &mut SplitMix64, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| lo + (hi - lo) * rng.next_f64() as f32).collect()
}

/// MiniGrid-like image values (object, colour, state indices 0..10) as f32.
fn images(rng: &mut SplitMix64, n: usize, channels: usize) -> Vec<f32> {
    (0..n * channels * 49).map(|_| (rng.next_u64() % 11) as f32).collect()
}

/// The five workloads of the issue on the native engine (the default).
///
/// `quick` uses fewer repetitions (about 1 s in all instead of several).
pub fn nn(quick: bool) -> Vec<NnBenchRow> {
    nn_with(Engine::Native, quick)
}

/// The five workloads on the given engine: MiniGrid CNN (3 channels, 4 actions) cross-entropy step
/// at batch 200; MLP 259-256-256-2 (tanh, MSE) step at batch 1024; Q-MLP 261-256-256-1 (weighted
/// regression) step at batch 1024; CNN and MLP action selection at batch 1. Adam lr 1e-4.
///
/// [`Engine::Burn`] needs the `reference-engine` feature (the benches and examples have it; the
/// `aim` binary does not): without it this panics with [`Engine::check`]'s message.
pub fn nn_with(engine: Engine, quick: bool) -> Vec<NnBenchRow> {
    let threads = rayon::current_num_threads();
    let scale = if quick { 1 } else { 4 };
    let eng = match engine {
        Engine::Native => "native",
        Engine::Burn => "burn",
    };
    let mut rows = Vec::new();
    let mut push = |name: &str, batch: usize, median_s: f64, target_s: f64, reps: usize| {
        rows.push(NnBenchRow {
            name: name.to_string(),
            engine: eng.to_string(),
            batch,
            median_s,
            target_s,
            meets_target: median_s <= target_s,
            reps,
            threads,
        })
    };
    let mut rng = SplitMix64::new(2025);

    // CNN training step, batch 200.
    let mut cnn = GridCnn::new(&CnnConfig::new(3, 4).with_engine(engine), 1);
    let x = images(&mut rng, 200, 3);
    let labels: Vec<usize> = (0..200).map(|_| (rng.next_u64() % 4) as usize).collect();
    let reps = 50 * scale;
    let t = median_time(20, reps, || {
        black_box(cnn.bc_step(&x, &labels));
    });
    push("cnn_train", 200, t, 1e-3, reps);

    // MLP training step, batch 1024.
    let mut mlp = PolicyMlp::new(&MlpConfig::new(259, 2).with_engine(engine), 2);
    let obs = uniform(&mut rng, 1024 * 259, -1.0, 1.0);
    let target = uniform(&mut rng, 1024 * 2, -1.0, 1.0);
    let reps = 15 * scale;
    let t = median_time(5, reps, || {
        black_box(mlp.bc_step(&obs, &target));
    });
    push("mlp_train", 1024, t, 12e-3, reps);

    // Q-MLP training step, batch 1024.
    let mut q = QMlp::new(&MlpConfig::new(259, 2).with_engine(engine), 3);
    let acts = uniform(&mut rng, 1024 * 2, -1.0, 1.0);
    let qt = uniform(&mut rng, 1024, -1.0, 1.0);
    let w = vec![1.0 / 1024.0; 1024];
    let t = median_time(5, reps, || {
        black_box(q.q_regression_step(&obs, &acts, &qt, &w));
    });
    push("qmlp_train", 1024, t, 12e-3, reps);

    // Batch-1 action selection.
    let img = images(&mut rng, 1, 3);
    let reps = 500 * scale;
    let t = median_time(200, reps, || {
        black_box(cnn.act(black_box(&img)));
    });
    push("cnn_act", 1, t, 30e-6, reps);
    let o = &obs[..259];
    let t = median_time(200, reps, || {
        black_box(mlp.act(black_box(o)));
    });
    push("mlp_act", 1, t, 30e-6, reps);
    rows
}
