//! `out_of_route_done` and `horizon` (`MakeOptions`), upstream's 0.4.3 `_is_out_of_road`:
//!
//! ```python
//! ret = not vehicle.on_lane
//! if self.config["out_of_route_done"]:
//!     ret = ret or vehicle.out_of_route
//! elif self.config["on_continuous_line_done"]:
//!     ret = ret or vehicle.on_yellow_continuous_line or vehicle.on_white_continuous_line or vehicle.crash_sidewalk
//! ```
//!
//! with `out_of_route = left < 0 or right < 0` from `_dist_to_route_left_right` (the ego's centre
//! against the current route road's edges). With the route test on, touching a continuous line
//! or the sidewalk no longer ends an episode; a step on the sidewalk that nothing else marks is
//! rewarded `-crash_sidewalk_penalty` = -0.0.
//!
//! The options are checked here by placing the ego ([`MetaDrive::step_to_pose`]); the
//! conformance against the real simulator is `metadrive_out_of_route_recordings.rs`.

use aim_envs::metadrive::env::{EgoPose, MetaDrive};
use aim_envs::registry::{make_metadrive, make_with, MakeOptions};
use aim_envs::metadrive::env::Split;
use aim_envs::Env;

fn env(out_of_route_done: bool) -> MetaDrive {
    let opts = MakeOptions { split: Some(Split::Test), out_of_route_done, ..MakeOptions::default() };
    make_metadrive("MetaDrive-Safe-v0", &opts).unwrap()
}

fn at(x: f64, y: f64, heading: f64) -> EgoPose {
    EgoPose { position: [x, y], heading, velocity: [5.0 * heading.cos(), 5.0 * heading.sin()] }
}

#[test]
fn defaults_are_upstreams() {
    let o = MakeOptions::default();
    assert!(!o.out_of_route_done);
    assert_eq!(o.horizon, None);
    let e = make_metadrive("MetaDrive-Safe-v0", &o).unwrap();
    assert!(!e.config().out_of_route_done);
    assert_eq!(e.max_episode_steps(), 1500);
    // Serialised options without the keys read as the defaults.
    let o: MakeOptions = serde_json::from_value(serde_json::json!({"actions": "full", "frame_stack": 1})).unwrap();
    assert!(!o.out_of_route_done && o.horizon.is_none());
}

#[test]
fn horizon_sets_the_truncation() {
    for (id, h) in [("MetaDrive-Safe-v0", 1500), ("MetaDrive-Safe-v0", 7), ("MetaDrive-Toy-v0", 1500)] {
        let opts = MakeOptions { horizon: Some(h), out_of_route_done: true, ..MakeOptions::default() };
        let mut e = make_metadrive(id, &opts).unwrap();
        assert_eq!(e.max_episode_steps(), h);
        assert!(e.config().out_of_route_done);
        if h == 7 {
            e.reset(Some(100));
            let mut last = None;
            for _ in 0..7 {
                last = Some(e.step(&aim_envs::Action::Continuous(vec![0.0, 0.0])).unwrap());
            }
            let last = last.unwrap();
            assert!(last.truncated && !last.terminated);
        }
    }
    let zero = MakeOptions { horizon: Some(0), ..MakeOptions::default() };
    let err = make_metadrive("MetaDrive-Safe-v0", &zero).err().expect("refused").to_string();
    assert!(err.contains("horizon"), "{err}");
}

#[test]
fn minigrid_refuses_them() {
    for o in [MakeOptions { out_of_route_done: true, ..MakeOptions::default() }, MakeOptions { horizon: Some(100), ..MakeOptions::default() }] {
        let err = make_with("MiniGrid-FourRooms-v0", &o).err().expect("refused").to_string();
        assert!(err.contains("MetaDrive option"), "{err}");
    }
}

/// Seed 1000 starts on a straight along +x: lanes 0..2 of the forward road at y = 7, 3.5, 0
/// (3.5 m wide), the yellow centre line at y = 8.75, the opposite road beyond it, the white edge
/// line at y = -1.75 and the sidewalk from y = -1.95 to -3.95.
#[test]
fn the_route_test_replaces_the_line_and_sidewalk_tests() {
    let cases = [
        // (y of the ego's centre, out_of_road by default, with out_of_route_done, out_of_route)
        (7.0, false, false, false),
        // Body over the yellow line, centre still on the route.
        (8.2, true, false, false),
        // Centre past the centre line: off the route, still on a lane (the opposite one).
        (9.0, true, true, true),
        // Body over the white edge line and the sidewalk, centre on lane 2.
        (-1.2, true, false, false),
        // Centre past the edge.
        (-1.9, true, true, true),
    ];
    for (y, default_oor, route_oor, out_of_route) in cases {
        for flag in [false, true] {
            let mut e = env(flag);
            e.reset(Some(1000));
            e.step_to_pose([0.0, 0.0], at(8.0, 0.0, 0.0)).unwrap();
            let st = e.step_to_pose([0.0, 0.0], at(9.0, y, 0.0)).unwrap();
            let want = if flag { route_oor } else { default_oor };
            assert_eq!(e.metrics().out_of_road, want, "y {y}, out_of_route_done {flag}");
            assert_eq!(st.terminated, want);
            assert_eq!(e.out_of_route(), out_of_route, "y {y}");
            if want {
                assert_eq!(st.reward, -5.0);
                assert_eq!(st.info.cost, 1.0);
            }
        }
    }
}

#[test]
fn a_step_on_the_sidewalk_is_rewarded_zero_when_it_does_not_end_the_episode() {
    let mut e = env(true);
    e.reset(Some(1000));
    e.step_to_pose([0.0, 1.0], at(8.0, 0.0, 0.0)).unwrap();
    // Centre 0.6 m inside the edge, the right side 0.33 m beyond it: on the sidewalk.
    let st = e.step_to_pose([0.0, 1.0], at(9.0, -1.15, 0.0)).unwrap();
    assert!(e.crash_sidewalk() && !e.out_of_route() && !e.metrics().out_of_road);
    assert_eq!(st.reward, 0.0);
    assert_eq!(st.info.cost, 0.0);
    assert!(!st.terminated);
    // 0.2 m further in, the side is 0.07 m short of the sidewalk: the driving reward again.
    let st = e.step_to_pose([0.0, 1.0], at(10.0, -0.95, 0.0)).unwrap();
    assert!(!e.crash_sidewalk());
    assert!(st.reward > 0.5, "{}", st.reward);
}

/// `sidewalk_done` (with `out_of_route_done`): the AIM authors' `HumanInTheLoopEnv` overrides
/// `_is_out_of_road` as `not on_lane or crash_sidewalk or out_of_route`, so the sidewalk ends
/// their expert's training episodes where upstream's route test alone lets them go on.
#[test]
fn sidewalk_done_ends_an_episode_on_the_sidewalk_as_the_authors_env() {
    let opts = MakeOptions { split: Some(Split::Test), out_of_route_done: true, sidewalk_done: true, ..MakeOptions::default() };
    let mut e = make_metadrive("MetaDrive-Safe-v0", &opts).unwrap();
    e.reset(Some(1000));
    e.step_to_pose([0.0, 1.0], at(8.0, 0.0, 0.0)).unwrap();
    // The same pose as above: centre on lane 2, the right side on the sidewalk.
    let st = e.step_to_pose([0.0, 1.0], at(9.0, -1.15, 0.0)).unwrap();
    assert!(e.crash_sidewalk() && !e.out_of_route() && e.metrics().out_of_road);
    assert!(st.terminated);
    assert_eq!((st.reward, st.info.cost), (-5.0, 1.0));
    // Over the yellow line but on the route: not the sidewalk, so the episode goes on as with
    // the route test alone.
    e.reset(Some(1000));
    e.step_to_pose([0.0, 0.0], at(8.0, 0.0, 0.0)).unwrap();
    let st = e.step_to_pose([0.0, 0.0], at(9.0, 8.2, 0.0)).unwrap();
    assert!(!st.terminated && !e.metrics().out_of_road);
    // Without the route test it means nothing (the sidewalk ends episodes already): refused.
    let err = make_metadrive("MetaDrive-Safe-v0", &MakeOptions { sidewalk_done: true, ..MakeOptions::default() }).err().expect("refused").to_string();
    assert!(err.contains("sidewalk_done") && err.contains("out_of_route_done"), "{err}");
    let err = make_with("MiniGrid-FourRooms-v0", &MakeOptions { sidewalk_done: true, ..MakeOptions::default() }).err().expect("refused").to_string();
    assert!(err.contains("MetaDrive option"), "{err}");
}
