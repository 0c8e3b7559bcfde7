//! The privileged planner on the benchmark's maps: success rate on the 50 test maps (seeds
//! 1000..1049, one episode each) and the 50 training maps (100..149), with the figures printed.
//! Run with `--release` (about a second per split); `--nocapture` shows the figures.

use aim_envs::metadrive::env::{DriveConfig, MetaDrive, Split};
use aim_envs::metadrive::planner::{run_episode, EpisodeReport, Planner};

struct Summary {
    success: f64,
    mean_return: f64,
    route_completion: f64,
    crash_rate: f64,
    crash_vehicle_rate: f64,
    crash_live_vehicle_rate: f64,
    crash_object_rate: f64,
    out_of_road_rate: f64,
    mean_cost: f64,
    mean_steps: f64,
}

fn evaluate(split: Split) -> (Summary, Vec<EpisodeReport>) {
    evaluate_with(DriveConfig::safe(split), split)
}

fn evaluate_with(cfg: DriveConfig, split: Split) -> (Summary, Vec<EpisodeReport>) {
    let mut env = MetaDrive::new("MetaDrive-Safe-v0", cfg).unwrap();
    let mut planner = Planner::default();
    let (start, n) = split.range();
    let reps: Vec<EpisodeReport> = (start..start + n)
        .map(|seed| run_episode(&mut env, &mut planner, seed, false))
        .collect();
    let nf = reps.len() as f64;
    let mean = |f: &dyn Fn(&EpisodeReport) -> f64| reps.iter().map(f).sum::<f64>() / nf;
    let s = Summary {
        success: mean(&|r| r.success as u8 as f64),
        mean_return: mean(&|r| r.ret),
        route_completion: mean(&|r| r.route_completion),
        crash_rate: mean(&|r| (r.crash_vehicle_steps + r.crash_object_steps > 0) as u8 as f64),
        crash_vehicle_rate: mean(&|r| (r.crash_vehicle_steps > 0) as u8 as f64),
        crash_live_vehicle_rate: mean(&|r| {
            (r.crash_vehicle_steps > r.crash_removed_steps) as u8 as f64
        }),
        crash_object_rate: mean(&|r| (r.crash_object_steps > 0) as u8 as f64),
        out_of_road_rate: mean(&|r| r.out_of_road as u8 as f64),
        mean_cost: mean(&|r| r.cost),
        mean_steps: mean(&|r| r.steps as f64),
    };
    (s, reps)
}

fn print(split: Split, s: &Summary, reps: &[EpisodeReport]) {
    println!(
        "{split:?}: success {:.2}, mean return {:.1}, route completion {:.3}, episodes with a crash {:.2} (vehicle {:.2}, of which with a live vehicle {:.2}; object {:.2}), out of road {:.2}, mean cost {:.2}, mean steps {:.0}",
        s.success, s.mean_return, s.route_completion, s.crash_rate, s.crash_vehicle_rate, s.crash_live_vehicle_rate, s.crash_object_rate, s.out_of_road_rate, s.mean_cost, s.mean_steps
    );
    for r in reps.iter().filter(|r| !r.success || r.cost > 0.0) {
        println!(
            "  seed {}: success {} route cut {} out_of_road {} steps {} completion {:.3} cost {} (vehicle {} of which removed {}, object {} steps)",
            r.seed, r.success, r.route_cut, r.out_of_road, r.steps, r.route_completion, r.cost, r.crash_vehicle_steps, r.crash_removed_steps, r.crash_object_steps
        );
    }
}

/// Success over the maps whose route no continuous line cuts (see `Planner::route_cuts`):
/// MetaDrive's out-ramps off roads not heading along +x lay a deceleration lane across the road
/// whose continuous line ends every episode that reaches it (8 of the 50 test maps, 7 of the 50
/// training maps), so at most 42/50 and 43/50 can succeed. With the ramp fix no route is cut
/// (`planner_solves_the_test_maps_with_the_ramp_fix`).
fn solvable_success(reps: &[EpisodeReport]) -> (usize, usize) {
    let solvable: Vec<&EpisodeReport> = reps.iter().filter(|r| !r.route_cut).collect();
    (
        solvable.iter().filter(|r| r.success).count(),
        solvable.len(),
    )
}

#[test]
fn planner_solves_the_test_maps() {
    let (s, reps) = evaluate(Split::Test);
    print(Split::Test, &s, &reps);
    let (ok, n) = solvable_success(&reps);
    println!("Test: {ok}/{n} of the maps without a route cut succeed");
    assert!(
        ok as f64 >= 0.95 * n as f64,
        "success {ok}/{n} on the solvable test maps"
    );
    assert!(n >= 40, "only {n} test maps are solvable");
}

#[test]
fn planner_solves_the_training_maps() {
    let (s, reps) = evaluate(Split::Train);
    print(Split::Train, &s, &reps);
    let (ok, n) = solvable_success(&reps);
    println!("Train: {ok}/{n} of the maps without a route cut succeed");
    assert!(
        ok as f64 >= 0.95 * n as f64,
        "success {ok}/{n} on the solvable training maps"
    );
}

/// With the ramp fix (`MapConfig::ramp_fix`: the out-ramps along their road) no line cuts a
/// route and every test map is finishable.
#[test]
fn planner_solves_the_test_maps_with_the_ramp_fix() {
    let mut cfg = DriveConfig::safe(Split::Test);
    cfg.map.ramp_fix = true;
    let (s, reps) = evaluate_with(cfg, Split::Test);
    print(Split::Test, &s, &reps);
    let cut: Vec<u64> = reps.iter().filter(|r| r.route_cut).map(|r| r.seed).collect();
    assert!(cut.is_empty(), "routes cut with the ramp fix: {cut:?}");
    let ok = reps.iter().filter(|r| r.success).count();
    println!("Test with the ramp fix: {ok}/{} succeed", reps.len());
    assert!(ok >= 47, "success {ok}/50 on the test maps with the ramp fix");
}

#[test]
fn planner_is_deterministic() {
    let mut env = MetaDrive::new("MetaDrive-Safe-v0", DriveConfig::safe(Split::Test)).unwrap();
    let mut planner = Planner::default();
    let a = run_episode(&mut env, &mut planner, 1003, true);
    let b = run_episode(&mut env, &mut planner, 1003, true);
    assert_eq!(a, b);
}

/// Diagnostic: `PLANNER_SEED=1001 cargo test --release --test metadrive_planner diagnose --
/// --ignored --nocapture` prints every step of one episode and writes
/// `/tmp/planner_<seed>.png` (the map with the trajectory and the final state).
#[test]
#[ignore]
fn diagnose() {
    use aim_envs::metadrive::render::{render, Scale, Scene, SceneVehicle, VehicleKind};
    use aim_envs::metadrive::traffic::TrafficState;
    use aim_envs::{Action, Env};
    let seed: u64 = std::env::var("PLANNER_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(1001);
    let split = if seed >= 1000 {
        Split::Test
    } else {
        Split::Train
    };
    let mut env = MetaDrive::new("MetaDrive-Safe-v0", DriveConfig::safe(split)).unwrap();
    let mut planner = Planner::default();
    env.reset(Some(seed));
    {
        let scen = env.scenario().unwrap();
        let nav = env.navigation().unwrap();
        for (k, &r) in nav.route_roads().iter().enumerate() {
            let range = scen.table.road_lanes(r);
            let id = &scen.table.roads[r].0;
            let l0 = &scen.table.lanes[range.start].lane;
            let lines: Vec<String> = range
                .clone()
                .map(|e| format!("{:?}", scen.table.lanes[e].lane.line_types))
                .collect();
            println!(
                "road {k}: {}->{} lanes {} len {:.1} radius {:.1} {}",
                id.from,
                id.to,
                range.len(),
                l0.length(),
                l0.radius(),
                lines.join(" ")
            );
        }
        for o in env
            .static_objects()
            .iter()
            .chain(env.broken_down_vehicles())
        {
            println!("object {:?} at {:?}", o.kind, o.center());
        }
    }
    let mut traj = vec![env.ego().state().position];
    let every: usize = std::env::var("PLANNER_EVERY")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    loop {
        let a = planner.act(&env);
        let d = planner.decision().clone();
        let st = env.ego().state().clone();
        let step = env.step(&Action::Continuous(a.to_vec())).unwrap();
        traj.push(env.ego().state().position);
        let m = env.metrics();
        let n = env.elapsed_steps();
        let show_vehicles = std::env::var("PLANNER_VEHICLES").is_ok();
        if n.is_multiple_of(every) || step.terminated || m.crash_vehicle || m.crash_object {
            if show_vehicles {
                for v in env.traffic().vehicles() {
                    let p = v.vehicle.state().position;
                    if (p[0] - st.position[0]).hypot(p[1] - st.position[1]) < 30.0 {
                        println!(
                            "    vehicle {:?} at ({:.1},{:.1}) hdg {:.2} v {:.1} lane {:?}",
                            v.state,
                            p[0],
                            p[1],
                            v.vehicle.state().heading,
                            v.vehicle.state().speed(),
                            v.lane(env.traffic().graph())
                        );
                    }
                }
            }
            println!(
                "{n}: pos ({:.1},{:.1}) hdg {:.3} v {:.1} place {:?} tgt {:?} leader {:?} vcurve {:.1} a {:.2} act [{:.2},{:.2}] cv {} co {} oor {}",
                st.position[0], st.position[1], st.heading, st.speed(), d.place.map(|p| (p.0, p.1, (p.2 * 10.0).round() / 10.0, (p.3 * 100.0).round() / 100.0)), d.target_slot,
                d.leader.map(|h| ((h.dist * 10.0).round() / 10.0, (h.speed * 10.0).round() / 10.0, h.kind)), d.curve_speed, d.accel, a[0], a[1], m.crash_vehicle, m.crash_object, m.out_of_road
            );
        }
        if m.out_of_road {
            let scen = env.scenario().unwrap();
            let nav = env.navigation().unwrap();
            println!(
                "out of road: on_lane {} current lane {:?}",
                nav.on_lane, scen.table.entry(nav.current_lane).index
            );
            let ego = env.ego_box();
            for seg in &scen.table.lines {
                if seg.overlaps_box(&ego) {
                    println!(
                        "  touches the line body at ({:.1},{:.1}) heading {:.3} length {:.1}",
                        seg.center.x, seg.center.y, seg.heading, seg.length
                    );
                }
            }
        }
        if step.terminated || step.truncated {
            println!(
                "end: success {} out_of_road {} completion {:.3}",
                m.arrive_dest, m.out_of_road, m.route_completion
            );
            break;
        }
    }
    let scen = env.scenario().unwrap();
    let mut scene = Scene::new(&scen.map);
    scene.objects = env.static_objects().to_vec();
    scene.objects.extend_from_slice(env.broken_down_vehicles());
    for v in env.traffic().vehicles() {
        if v.state == TrafficState::Removed {
            continue;
        }
        let kind = if v.state == TrafficState::Parked {
            VehicleKind::Parked
        } else {
            VehicleKind::Traffic
        };
        let s = v.vehicle.state();
        scene
            .vehicles
            .push(SceneVehicle::new(kind, v.class, s.position, s.heading));
    }
    let s = env.ego().state();
    scene.vehicles.push(SceneVehicle::new(
        VehicleKind::Ego,
        aim_envs::metadrive::geometry::VehicleClass::Default,
        s.position,
        s.heading,
    ));
    scene.trajectory = Some(traj);
    let img = render(&scene, Scale::PixelsPerMetre(3.0));
    let path = format!("/tmp/planner_{seed}.png");
    std::fs::write(&path, png(img.width, img.height, &img.data)).unwrap();
    println!("wrote {path}");
}

/// A PNG of an RGB image (zlib "stored" blocks, no compression).
fn png(width: usize, height: usize, rgb: &[u8]) -> Vec<u8> {
    fn crc32(data: &[u8]) -> u32 {
        let mut c = 0xffff_ffffu32;
        for &b in data {
            c ^= b as u32;
            for _ in 0..8 {
                c = if c & 1 != 0 {
                    0xedb8_8320 ^ (c >> 1)
                } else {
                    c >> 1
                };
            }
        }
        !c
    }
    fn chunk(out: &mut Vec<u8>, kind: &[u8], data: &[u8]) {
        out.extend_from_slice(&(data.len() as u32).to_be_bytes());
        let mut body = kind.to_vec();
        body.extend_from_slice(data);
        out.extend_from_slice(&body);
        out.extend_from_slice(&crc32(&body).to_be_bytes());
    }
    let mut raw = Vec::with_capacity((width * 3 + 1) * height);
    for row in rgb.chunks(width * 3) {
        raw.push(0);
        raw.extend_from_slice(row);
    }
    let mut z = vec![0x78, 0x01];
    let blocks: Vec<&[u8]> = raw.chunks(65535).collect();
    for (i, b) in blocks.iter().enumerate() {
        z.push((i + 1 == blocks.len()) as u8);
        z.extend_from_slice(&(b.len() as u16).to_le_bytes());
        z.extend_from_slice(&(!(b.len() as u16)).to_le_bytes());
        z.extend_from_slice(b);
    }
    let (mut a, mut bsum) = (1u32, 0u32);
    for &x in &raw {
        a = (a + x as u32) % 65521;
        bsum = (bsum + a) % 65521;
    }
    z.extend_from_slice(&((bsum << 16) | a).to_be_bytes());
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    let mut ihdr = Vec::new();
    ihdr.extend_from_slice(&(width as u32).to_be_bytes());
    ihdr.extend_from_slice(&(height as u32).to_be_bytes());
    ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
    chunk(&mut out, b"IHDR", &ihdr);
    chunk(&mut out, b"IDAT", &z);
    chunk(&mut out, b"IEND", &[]);
    out
}

/// Tuning sweep: `cargo test --release --test metadrive_planner sweep -- --ignored --nocapture`.
#[test]
#[ignore]
fn sweep() {
    use aim_envs::metadrive::planner::PlannerConfig;
    for lag in [0.0, 0.1, 0.2] {
        for bw in [0.8, 1.2, 1.8] {
            let cfg = PlannerConfig {
                lag_compensation: lag,
                steer_bandwidth: bw,
                ..PlannerConfig::default()
            };
            let mut line = format!("lag {lag} bw {bw}:");
            for split in [Split::Test, Split::Train] {
                let mut env =
                    MetaDrive::new("MetaDrive-Safe-v0", DriveConfig::safe(split)).unwrap();
                let mut planner = Planner::new(cfg.clone());
                let (start, n) = split.range();
                let reps: Vec<EpisodeReport> = (start..start + n)
                    .map(|seed| run_episode(&mut env, &mut planner, seed, false))
                    .collect();
                let succ = reps.iter().filter(|r| r.success).count();
                let oor = reps.iter().filter(|r| r.out_of_road).count();
                let crash = reps
                    .iter()
                    .filter(|r| r.cost > 0.0 && !r.out_of_road)
                    .count();
                line += &format!(" {split:?} success {succ}/{n} oor {oor} crash-only {crash};");
            }
            println!("{line}");
        }
    }
}
