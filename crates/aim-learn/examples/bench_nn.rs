//! Prints the network benchmark: `cargo run --release -p aim-learn --example bench_nn [-- burn] [quick]`
//! (examples build with the `reference-engine` feature, through the self dev-dependency).
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads = std::env::var("RAYON_NUM_THREADS").ok().and_then(|s| s.parse().ok());
    let n = aim_learn::init_threads(threads);
    let quick = args.iter().any(|a| a == "quick");
    let engines: Vec<aim_learn::Engine> = if args.iter().any(|a| a == "burn") {
        vec![aim_learn::Engine::Native, aim_learn::Engine::Burn]
    } else {
        vec![aim_learn::Engine::Native]
    };
    println!("threads {n}");
    for e in engines {
        for r in aim_learn::bench::nn_with(e, quick) {
            println!(
                "{:<11} {:<6} batch {:>4}  median {:>9.1} us  target {:>7.0} us  {}",
                r.name,
                r.engine,
                r.batch,
                r.median_s * 1e6,
                r.target_s * 1e6,
                if r.meets_target { "ok" } else { "MISSED" }
            );
        }
    }
}
