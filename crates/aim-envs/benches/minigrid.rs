//! Reset and step speed of the native MiniGrid (`cargo bench -p aim-envs`).

use aim_envs::{make, Action, Env};
use criterion::{criterion_group, criterion_main, Criterion};

fn bench(c: &mut Criterion) {
    for id in ["MiniGrid-MultiRoom-N6-S6-v0", "MiniGrid-FourRooms-v0"] {
        let mut env = make(id).unwrap();
        let mut seed = 0u64;
        c.bench_function(&format!("{id}/reset"), |b| {
            b.iter(|| {
                seed += 1;
                env.reset(Some(seed))
            })
        });
        env.reset(Some(0));
        let mut t = 0u64;
        c.bench_function(&format!("{id}/step"), |b| {
            b.iter(|| {
                t += 1;
                let a = Action::Discrete((aim_envs::rng::splitmix64(t) % 7) as usize);
                let s = env.step(&a).unwrap();
                if s.done() {
                    env.reset(None);
                }
                s.reward
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
