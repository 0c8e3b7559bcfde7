//! The ramp fix (`MapConfig::ramp_fix`, `MakeOptions::ramp_fix`): upstream's `create_extension`
//! (`component/pgblock/create_pg_block_utils.py`, line 29) ends a ramp's merge taper along world
//! +x whatever the road's heading, so an out-ramp off a road not heading along +x lays its
//! deceleration lane, and the exit ramp after it, across the road. These tests check that the
//! default keeps upstream's geometry, that the fix lays the ramps along their road and changes
//! nothing else, and that no line of a fixed out-ramp is in the way of a car on the road's lanes.
//! The planner's success with the fix is in `metadrive_planner.rs`.

use aim_envs::metadrive::blocks::{Block, BlockType};
use aim_envs::metadrive::env::{DriveConfig, MetaDrive, Split};
use aim_envs::metadrive::geometry::{OrientedBox, Vec2};
use aim_envs::metadrive::lane::Lane;
use aim_envs::metadrive::map::{compare, Map, MapConfig};
use aim_envs::metadrive::navigation::LaneTable;
use aim_envs::metadrive::network::{LaneIndex, RoadId};
use aim_envs::registry::{make_metadrive, make_with, MakeOptions};

fn fixed() -> MapConfig {
    MapConfig { ramp_fix: true, ..MapConfig::default() }
}

fn seeds() -> impl Iterator<Item = u64> {
    (100..150).chain(1000..1050)
}

/// The angle between two headings (rad), in [0, pi].
fn angle_between(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

/// An out-ramp's two main roads: the deceleration road (main lanes plus the deceleration lane)
/// and the road beside the exit ramp's bends (the block's socket).
fn out_ramp_roads(b: &Block) -> (RoadId, RoadId) {
    let start = b.pre_socket.as_ref().expect("an out-ramp plugs into a socket").positive.to.clone();
    (RoadId::new(start, b.road_node(0, 0)), RoadId::new(b.road_node(0, 0), b.road_node(0, 1)))
}

/// The out-ramps whose road does not head along +x, on `map`.
fn crooked_out_ramps(map: &Map) -> Vec<&Block> {
    map.blocks
        .iter()
        .filter(|b| b.block_type == BlockType::OutRamp)
        .filter(|b| {
            let (dec, _) = out_ramp_roads(b);
            map.network.lanes(&dec).expect("deceleration road")[0].heading_at(0.0).abs() > 1e-3
        })
        .collect()
}

#[test]
fn the_default_is_upstreams_geometry() {
    assert!(!MapConfig::default().ramp_fix);
    assert!(!MakeOptions::default().ramp_fix);
    assert!(!DriveConfig::safe(Split::Test).map.ramp_fix);
    // Seed 1004's out-ramp 2R, after a right curve, heads at -99.3 deg; upstream's deceleration
    // lane (the 4th lane of `1C0_1_ -> 2R0_0_`) runs from the end of the decoration lane, laid
    // along +x, back to the road's right side: 24.5 deg off the road, across its lanes.
    let m = Map::generate(1004, &MapConfig::default()).unwrap();
    let road = m.network.lanes(&RoadId::new("1C0_1_", "2R0_0_")).unwrap();
    assert_eq!(road.len(), 4);
    let off = angle_between(road[3].heading_at(0.0), road[0].heading_at(0.0)).to_degrees();
    assert!((off - 24.54).abs() < 0.05, "deceleration lane {off:.2} deg off the road");
    let dec = m.blocks[2].network.decoration_lanes();
    assert_eq!(dec.len(), 1);
    assert!(dec[0].heading_at(0.0).abs() < 1e-12, "upstream's decoration lane heads along +x");
}

#[test]
fn with_the_fix_the_out_ramps_run_along_their_road() {
    let mut crooked = 0;
    for seed in seeds() {
        let m = Map::generate(seed, &fixed()).unwrap();
        for b in m.blocks.iter().filter(|b| b.block_type == BlockType::OutRamp) {
            let (dec_road, beside_road) = out_ramp_roads(b);
            let lanes = m.network.lanes(&dec_road).unwrap();
            let n = m.network.lanes(&beside_road).unwrap().len();
            assert_eq!(lanes.len(), n + 1, "seed {seed} {}: main lanes and the deceleration lane", b.name);
            let (main, deacc) = (&lanes[n - 1], &lanes[n]);
            let h = main.heading_at(0.0);
            crooked += (h.abs() > 1e-3) as usize;
            assert!(angle_between(deacc.heading_at(0.0), h) < 1e-9, "seed {seed} {}: deceleration lane not along the road", b.name);
            // One lane width right of the road's rightmost lane, from the decoration lane's end
            // (`extension_length` along the road) to the road's end.
            let w = main.width;
            let ext = b.param("extension_length");
            for (p, s) in [(deacc.start(), ext), (deacc.end(), main.length())] {
                let (ls, lat) = main.local_coordinates(p);
                assert!((ls - s).abs() < 1e-6 && (lat - w).abs() < 1e-6, "seed {seed} {}: deceleration lane at s {ls} lateral {lat}", b.name);
            }
            let dec = b.network.decoration_lanes();
            assert_eq!(dec.len(), 1, "seed {seed} {}", b.name);
            assert!(angle_between(dec[0].heading_at(0.0), h) < 1e-9, "seed {seed} {}: decoration lane not along the road", b.name);
            assert!((dec[0].length() - ext).abs() < 1e-6);
            // The exit ramp: right then left by 10 deg each, so it ends parallel to the road.
            let last = m.network.lanes(&RoadId::new(b.road_node(1, 2), b.road_node(1, 3))).expect("the ramp's straight");
            assert!(angle_between(last[0].heading_at(0.0), h) < 1e-9, "seed {seed} {}: the exit ramp's end is not parallel to the road", b.name);
        }
    }
    // 16 of the 100 maps have an out-ramp off a road not heading along +x.
    assert_eq!(crooked, 16);
}

#[test]
fn with_the_fix_the_in_ramps_taper_runs_along_their_road() {
    let mut crooked = 0;
    for seed in seeds() {
        let m = Map::generate(seed, &fixed()).unwrap();
        for b in m.blocks.iter().filter(|b| b.block_type == BlockType::InRamp) {
            // The acceleration lane is the last lane of part 0's second road; the decoration lane
            // continues it for `extension_length`.
            let acc_road = RoadId::new(b.road_node(0, 0), b.road_node(0, 1));
            let acc = m.network.lanes(&acc_road).unwrap().last().unwrap().clone();
            let h = acc.heading_at(0.0);
            crooked += (h.abs() > 1e-3) as usize;
            let dec = b.network.decoration_lanes();
            assert_eq!(dec.len(), 1);
            assert!(angle_between(dec[0].heading_at(0.0), h) < 1e-9, "seed {seed} {}", b.name);
            let (ls, lat) = acc.local_coordinates(dec[0].end());
            assert!((ls - acc.length() - b.param("extension_length")).abs() < 1e-6 && lat.abs() < 1e-6, "seed {seed} {}", b.name);
        }
    }
    assert!(crooked > 0, "no in-ramp off a road not heading along +x");
}

/// The fix changes the ramps only: with it, every map is upstream's but for its ramps' lanes
/// (decoration lanes, and an out-ramp's deceleration lane and exit ramp off a road not heading
/// along +x), except where the generator's overlap tests decide otherwise (seed 1004: upstream's
/// crossing ramp overlapped the map on the first two tries, the fixed one fits on the first, so
/// its parameters and what follows differ).
#[test]
fn the_fix_changes_the_ramps_only() {
    for seed in seeds() {
        let up = Map::generate(seed, &MapConfig::default()).unwrap();
        let fx = Map::generate(seed, &fixed()).unwrap();
        let mismatches = compare(&fx, &up);
        if seed == 1004 {
            assert!(mismatches.iter().any(|m| m.what == "block 2 param length"), "{mismatches:?}");
            assert_eq!(up.blocks[2].trials(), 3);
            assert_eq!(fx.blocks[2].trials(), 1);
            assert_eq!(fx.ego.route.checkpoints, up.ego.route.checkpoints);
            continue;
        }
        let ramp_nodes: Vec<String> = fx
            .blocks
            .iter()
            .filter(|b| crooked_out_ramps(&fx).iter().any(|c| c.name == b.name))
            .map(|b| format!("{}R1_", b.index))
            .collect();
        for m in &mismatches {
            let on_ramp = m.what.contains("decoration")
                || ramp_nodes.iter().any(|n| m.what.contains(n.as_str()))
                || crooked_out_ramps(&fx).iter().any(|b| {
                    let (dec, _) = out_ramp_roads(b);
                    m.what.contains(&format!("{}#", dec.lane(3)))
                });
            assert!(on_ramp, "seed {seed}: {m}");
        }
        assert_eq!(fx.ego, up.ego, "seed {seed}");
    }
}

/// A car (4.515 m x 1.852 m, grown by 0.2 m on each side) centred on each main lane of an
/// out-ramp's roads, every 0.5 m: whether it touches a continuous or side line.
fn blocked_main_lanes(map: &Map) -> Vec<(String, LaneIndex, f64)> {
    let table = LaneTable::new(map);
    let mut out = Vec::new();
    for b in map.blocks.iter().filter(|b| b.block_type == BlockType::OutRamp) {
        let (dec_road, beside_road) = out_ramp_roads(b);
        let n = map.network.lanes(&beside_road).unwrap().len();
        for road in [&dec_road, &beside_road] {
            let lanes: &[Lane] = map.network.lanes(road).unwrap();
            for (i, lane) in lanes.iter().take(n).enumerate() {
                let mut s = 0.0;
                while s <= lane.length() {
                    let c = lane.position(s, 0.0);
                    let car = OrientedBox::new(Vec2::from(c), lane.heading_at(s), 4.515 + 0.4, 1.852 + 0.4);
                    if table.touches_prohibited_line(&car) {
                        out.push((b.name.clone(), road.lane(i), s));
                        break;
                    }
                    s += 0.5;
                }
            }
        }
    }
    out
}

#[test]
fn no_line_of_a_fixed_out_ramp_is_in_the_way() {
    for seed in seeds() {
        let m = Map::generate(seed, &fixed()).unwrap();
        let blocked = blocked_main_lanes(&m);
        assert!(blocked.is_empty(), "seed {seed}: {blocked:?}");
    }
    // Upstream's: on seed 1004 the deceleration lane's continuous right line crosses every
    // main lane of the deceleration road.
    let m = Map::generate(1004, &MapConfig::default()).unwrap();
    let blocked = blocked_main_lanes(&m);
    for i in 0..3 {
        assert!(blocked.iter().any(|(_, l, _)| *l == LaneIndex::new("1C0_1_", "2R0_0_", i)), "{blocked:?}");
    }
}

#[test]
fn the_option_reaches_the_maps_and_refuses_recorded_scenarios() {
    let opts = MakeOptions { split: Some(Split::Test), ramp_fix: true, ..MakeOptions::default() };
    let mut env: MetaDrive = make_metadrive("MetaDrive-Safe-v0", &opts).unwrap();
    assert!(env.config().map.ramp_fix);
    let scen = env.load_scenario(1004).unwrap();
    let fx = Map::generate(1004, &fixed()).unwrap();
    assert!(compare(&scen.map, &fx).is_empty());
    // Recorded scenarios are upstream's maps: not with the fix.
    let path = format!("{}/../../fixtures/metadrive/safe_maps_seed1000-1049.json", env!("CARGO_MANIFEST_DIR"));
    let rec = MakeOptions { scenarios: Some(path.clone()), ..opts.clone() };
    let err = make_metadrive("MetaDrive-Safe-v0", &rec).err().expect("refused").to_string();
    assert!(err.contains("ramp fix") && err.contains(&path), "{err}");
    assert!(make_metadrive("MetaDrive-Safe-v0", &MakeOptions { ramp_fix: false, ..rec }).is_ok());
    let mut cfg = DriveConfig::safe(Split::Test);
    cfg.map.ramp_fix = true;
    cfg.source = aim_envs::metadrive::env::ScenarioSource::Recorded(Default::default());
    assert!(MetaDrive::new("MetaDrive-Safe-v0", cfg).is_err());
    // A MetaDrive option.
    let mg = MakeOptions { ramp_fix: true, ..MakeOptions::default() };
    assert!(make_with("MiniGrid-FourRooms-v0", &mg).is_err());
    // Serialised options without the key read as upstream's geometry.
    let v = serde_json::json!({"actions": "full", "frame_stack": 1});
    let o: MakeOptions = serde_json::from_value(v).unwrap();
    assert!(!o.ramp_fix);
}
