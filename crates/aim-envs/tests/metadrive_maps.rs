//! MetaDrive procedural maps against the recorded fixtures: every seed of the training and test
//! splits is generated from the seed alone and compared with the recorded blocks, lanes, spawn and
//! route; plus numpy reference values for the random generator and lane geometry checks.

use aim_envs::metadrive::lane::{Lane, LineType};
use aim_envs::metadrive::map::{check_fixture_maps, compare, Map, MapConfig};
use aim_envs::metadrive::network::LaneIndex;
use aim_envs::metadrive::random_state::{hash_seed, int_list_from_bigint, RandomState};
use serde_json::Value;

fn fixture(name: &str) -> Value {
    let path = format!(
        "{}/../../fixtures/metadrive/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).expect("fixture JSON")
}

fn check_file(name: &str) {
    let v = fixture(name);
    let checks = check_fixture_maps(&v, &MapConfig::default()).expect("fixture format");
    assert_eq!(checks.len(), 50);
    let failed: Vec<String> = checks
        .iter()
        .filter(|c| !c.mismatches.is_empty())
        .map(|c| {
            let first: Vec<String> = c.mismatches.iter().take(5).map(|m| m.to_string()).collect();
            format!(
                "seed {}: {} mismatches, first: {}",
                c.seed,
                c.mismatches.len(),
                first.join("; ")
            )
        })
        .collect();
    assert!(
        failed.is_empty(),
        "{} of 50 seeds differ:\n{}",
        failed.len(),
        failed.join("\n")
    );
}

#[test]
fn training_split_maps_match_fixtures() {
    check_file("safe_maps_seed100-149.json");
}

#[test]
fn test_split_maps_match_fixtures() {
    check_file("safe_maps_seed1000-1049.json");
}

#[test]
fn tampered_fixture_fails() {
    let v = fixture("safe_maps_seed100-149.json");
    let mut seed = v["100"].clone();
    let good = Map::from_fixture_json(&seed).expect("fixture");
    let generated = Map::generate(100, &MapConfig::default()).expect("map");
    assert!(compare(&generated, &good).is_empty());
    // Move one lane end by 5 cm, change a parameter and a line type.
    let straight = seed["lanes"]
        .as_array()
        .and_then(|a| a.iter().rposition(|l| l["kind"] == "straight"))
        .expect("a straight lane");
    let x = seed["lanes"][straight]["end"][0].as_f64().expect("end x");
    seed["lanes"][straight]["end"][0] = Value::from(x + 0.05);
    seed["blocks"][1]["config"]["length"] = Value::from(57.5);
    seed["lanes"][0]["line_types"][1] = Value::from("ROAD_EDGE_BOUNDARY");
    let bad = Map::from_fixture_json(&seed).expect("tampered fixture still parses");
    assert_eq!(bad.network.lane_count(), good.network.lane_count());
    assert!(good.network.lane_count() > 50);
    let mism = compare(&generated, &bad);
    assert!(
        mism.iter().any(|m| m.what.contains("param length")),
        "{mism:?}"
    );
    assert!(mism.iter().any(|m| m.what.ends_with(" end")), "{mism:?}");
    assert!(
        mism.iter().any(|m| m.what.contains("line_types")),
        "{mism:?}"
    );
    // A different seed's map differs too.
    let other = Map::generate(101, &MapConfig::default()).expect("map");
    assert!(!compare(&other, &good).is_empty());
}

#[test]
fn generator_matches_numpy() {
    // hashlib.sha512(b"100").digest()[:8] little-endian, split into 32-bit words.
    assert_eq!(hash_seed(100), 0x0517_303a_f730_3c64);
    assert_eq!(
        int_list_from_bigint(hash_seed(100)),
        vec![4_147_133_540, 85_405_754]
    );
    // get_np_random(100): random_sample, randint(0,10000), randint(0,1e6), randint(3),
    // uniform(40,80), choice(3,p=[.2,.5,.3]), choice(15, p=v2 block distribution),
    // shuffle(range(10)), standard_normal x2, normal(1,2), randint(0,2**40), randint(5,6),
    // randint(-3,7) (numpy 2.4.6 legacy RandomState).
    let mut r = RandomState::from_metadrive_seed(100);
    assert_eq!(r.random_sample(), 0.33714631601867096);
    assert_eq!(r.randint(0, 10_000), 8956);
    assert_eq!(r.randint(0, 1_000_000), 259_140);
    assert_eq!(r.randint(0, 3), 2);
    assert_eq!(r.uniform(40.0, 80.0), 76.54664770805657);
    assert_eq!(r.choice_weighted(&[0.2, 0.5, 0.3]), 0);
    let mut p = vec![0.3, 0.1, 0.1, 0.1, 0.15, 0.15, 0.1];
    p.extend([0.0; 8]);
    assert_eq!(r.choice_weighted(&p), 5);
    let mut x: Vec<i32> = (0..10).collect();
    r.shuffle(&mut x);
    assert_eq!(x, vec![8, 5, 6, 2, 3, 0, 7, 4, 1, 9]);
    assert_eq!(r.standard_normal(), -1.1402338227452182);
    assert_eq!(r.standard_normal(), -0.4712631921835451);
    assert_eq!(r.normal(1.0, 2.0), 2.8850064771624107);
    assert_eq!(r.randint(0, 1 << 40), 885_554_883_208);
    assert_eq!(r.randint(5, 6), 5);
    assert_eq!(r.randint(-3, 7), -2);
    // np.random.RandomState(12345): random_sample, randint(0, 100).
    let mut r = RandomState::new(12345);
    assert_eq!(r.random_sample(), 0.9296160928171479);
    assert_eq!(r.randint(0, 100), 29);
    assert_eq!(
        RandomState::from_metadrive_seed(0).random_sample(),
        0.05436005625078322
    );
}

#[test]
fn spawn_and_route_of_seed_100() {
    let m = Map::generate(100, &MapConfig::default()).expect("map");
    assert_eq!(m.ego.spawn_lane, LaneIndex::new(">", ">>", 2));
    assert!((m.ego.position[0] - 5.0).abs() < 1e-12 && m.ego.position[1].abs() < 1e-12);
    assert_eq!(
        m.ego.route.checkpoints.first().map(String::as_str),
        Some(">")
    );
    assert_eq!(
        m.ego.route.checkpoints.last().map(String::as_str),
        Some("3O2_3_")
    );
    assert!((m.ego.route.total_length - 521.99).abs() < 0.01);
}

#[test]
fn geometry_round_trips() {
    let b = [LineType::Broken; 2];
    let lanes = [
        Lane::straight([3.0, -4.0], [40.0, 25.0], 3.5, b),
        Lane::circular([10.0, -30.0], 30.0, 1.2, 1.5, true, 3.5, b),
        Lane::circular([-5.0, 12.0], 18.0, -2.9, 2.0, false, 3.5, b),
    ];
    for l in &lanes {
        let len = l.length();
        for k in 0..=10 {
            let s = len * k as f64 / 10.0;
            for lat in [-1.7, 0.0, 0.9] {
                let p = l.position(s, lat);
                let (s2, lat2) = l.local_coordinates(p);
                assert!(
                    (s - s2).abs() < 1e-9 && (lat - lat2).abs() < 1e-9,
                    "{s},{lat} -> {s2},{lat2}"
                );
                if k > 0 && k < 10 {
                    assert!(l.on_lane(p));
                }
            }
        }
    }
    // Heading on arcs: tangent to the circle, turning right (clockwise) or left.
    let cw = &lanes[1];
    let h0 = cw.heading_at(0.0);
    let h1 = cw.heading_at(cw.length());
    assert!(
        (h0 - h1 - 1.5).abs() < 1e-12,
        "clockwise heading decreases by the sweep"
    );
    let ccw = &lanes[2];
    assert!((ccw.heading_at(ccw.length()) - ccw.heading_at(0.0) - 2.0).abs() < 1e-12);
    // Tangent check by finite difference.
    for l in &lanes[1..] {
        let s = l.length() / 3.0;
        let a = l.position(s - 1e-4, 0.0);
        let c = l.position(s + 1e-4, 0.0);
        let fd = (c[1] - a[1]).atan2(c[0] - a[0]);
        let h = l.heading_at(s);
        assert!((fd - h).sin().abs() < 1e-6 && (fd - h).cos() > 0.0);
    }
}

#[test]
fn overlap_retries_happen_where_upstream_retried() {
    // Seeds 1004 and 1017 need a second construction of one block (its first parameters made its
    // sidewalk overlap an earlier road); the other seeds build every block at the first try.
    for seed in [1004u64, 1017] {
        let m = Map::generate(seed, &MapConfig::default()).expect("map");
        assert!(
            m.blocks.iter().any(|b| b.trials() > 1),
            "seed {seed} should retry"
        );
    }
    let m = Map::generate(1000, &MapConfig::default()).expect("map");
    assert!(m.blocks.iter().skip(1).all(|b| b.trials() == 1));
}

#[test]
fn recorded_traffic_lies_on_block_spawn_roads() {
    // Upstream spawns each block's traffic on `get_intermediate_spawn_lanes()` and lists the
    // groups in reverse block order with the block's entry road as trigger.
    let mut vehicles = 0;
    for name in ["safe_maps_seed100-149.json", "safe_maps_seed1000-1049.json"] {
        let v = fixture(name);
        for (k, m) in v.as_object().expect("object keyed by seed") {
            let seed: u64 = k.parse().expect("seed key");
            let g = Map::generate(seed, &MapConfig::default()).expect("map");
            let f = Map::from_fixture_json(m).expect("fixture");
            let blocks: Vec<_> = g.blocks.iter().skip(1).rev().collect();
            assert_eq!(blocks.len(), f.traffic.len());
            for (b, t) in blocks.iter().zip(&f.traffic) {
                assert_eq!(b.trigger_road(), Some(&t.trigger_road), "seed {seed}");
                let roads = b.intermediate_spawn_roads();
                for veh in &t.vehicles {
                    assert!(
                        roads.contains(&veh.lane.road()),
                        "seed {seed}: {} not a spawn road of {}",
                        veh.lane,
                        b.name
                    );
                    vehicles += 1;
                }
            }
        }
    }
    assert!(vehicles > 300);
}
