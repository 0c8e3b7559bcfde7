//! Profiling helper: CNN forward vs training step, one thread.
use aim_learn::*;
use std::time::Instant;
fn main() {
    init_threads(Some(1));
    let mut rng = SplitMix64::new(1);
    let x: Vec<f32> = (0..200 * 147).map(|_| (rng.next_u64() % 11) as f32).collect();
    let l: Vec<usize> = (0..200).map(|_| (rng.next_u64() % 4) as usize).collect();
    let mut cnn = GridCnn::new(&CnnConfig::new(3, 4), 1);
    for _ in 0..50 { cnn.bc_step(&x, &l); }
    let mut f = Vec::new(); let mut t = Vec::new();
    for _ in 0..200 {
        let s = Instant::now(); std::hint::black_box(cnn.forward(&x)); f.push(s.elapsed().as_secs_f64());
        let s = Instant::now(); std::hint::black_box(cnn.bc_step(&x, &l)); t.push(s.elapsed().as_secs_f64());
    }
    f.sort_by(|a, b| a.partial_cmp(b).unwrap()); t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("forward b200 {:.1} us, train b200 {:.1} us", f[100] * 1e6, t[100] * 1e6);
}
