//! MetaDrive's IDM policy (`policy/idm_policy.py`) for traffic vehicles: the objects ahead and
//! behind in the neighbouring lanes, the lane-change policy, and the action (heading and lateral
//! PID steering, IDM acceleration).

use super::{LaneGraph, LaneId, TrafficVehicle};
use crate::metadrive::geometry::wrap_to_pi;

/// IDM's cruise speed, km/h (`NORMAL_SPEED`).
pub const NORMAL_SPEED: f64 = 30.0;
/// IDM's speed while waiting for a forced lane change, km/h (`CREEP_SPEED`).
pub const CREEP_SPEED: f64 = 5.0;
/// Speed assumed for an empty lane when comparing lanes, km/h (`MAX_SPEED`).
pub const IDM_MAX_SPEED: f64 = 100.0;
/// IDM jam distance, metres (`DISTANCE_WANTED`; centre-to-centre as upstream measures it).
pub const DISTANCE_WANTED: f64 = 10.0;
/// IDM time gap, seconds (`TIME_WANTED`, multiplied by a speed in km/h as upstream does).
pub const TIME_WANTED: f64 = 1.5;
/// IDM velocity exponent (`DELTA`).
pub const IDM_DELTA: f64 = 10.0;
/// IDM comfortable deceleration factor (`-ACC_FACTOR * DEACC_FACTOR`).
pub const IDM_DECEL: f64 = 5.0;
/// Steps between lane-change considerations (`LANE_CHANGE_FREQ`).
pub const LANE_CHANGE_FREQ: i64 = 50;
/// Speed gain a lane change must bring, km/h (`LANE_CHANGE_SPEED_INCREASE`).
pub const LANE_CHANGE_SPEED_INCREASE: f64 = 10.0;
/// Free gap needed ahead and behind in the target lane, metres (`SAFE_LANE_CHANGE_DISTANCE`).
pub const SAFE_LANE_CHANGE_DISTANCE: f64 = 15.0;
/// How far ahead and behind objects are searched along the lanes, metres (`MAX_LONG_DIST`).
pub const MAX_LONG_DIST: f64 = 30.0;

/// Radius of the lidar broad phase that gathers the objects the IDM considers, metres
/// (`get_surrounding_objects(radius=50)`; compared with centre distances here, padded by half a
/// long vehicle).
pub const SURROUNDING_RADIUS: f64 = 50.0 + 2.5;

/// Something the IDM sees: a vehicle (traffic, ego, broken-down) or a static object.
#[derive(Clone, Copy, Debug)]
pub(super) struct Obj {
    pub(super) pos: [f64; 2],
    pub(super) vel_kmh: [f64; 2],
    pub(super) speed_kmh: f64,
    pub(super) lane: LaneId,
    /// Longitudinal position on `lane`.
    pub(super) s: f64,
    /// Index of the traffic vehicle it is, if it is one.
    pub(super) owner: Option<usize>,
}

/// Objects ahead and behind in the left, own and right lanes (`FrontBackObjects`). Distances
/// are `None` where the lane does not exist and [`MAX_LONG_DIST`] where nothing was found.
#[derive(Clone, Copy, Debug)]
struct FrontBack {
    front: [Option<usize>; 3],
    back: [Option<usize>; 3],
    front_dist: [Option<f64>; 3],
    back_dist: [Option<f64>; 3],
}

/// Reads a distance that upstream asserts exists; a missing lane reads as 0 (the lane-change
/// branches that call this only run when the lane exists).
fn dist(d: Option<f64>) -> f64 {
    d.unwrap_or(0.0)
}

/// `FrontBackObjects.get_find_front_back_objs`: the nearest objects ahead and behind (within
/// [`MAX_LONG_DIST`] along the lanes) in `lanes` = [left, own, right], looking into the next
/// lane ahead and the previous lane behind when the lane itself has none.
fn front_back(
    g: &LaneGraph,
    objs: &[Obj],
    me: usize,
    lanes: [Option<LaneId>; 3],
    position: [f64; 2],
) -> FrontBack {
    let mut fb = FrontBack {
        front: [None; 3],
        back: [None; 3],
        front_dist: [None; 3],
        back_dist: [None; 3],
    };
    for (i, lane) in lanes.iter().enumerate() {
        let Some(lane) = *lane else { continue };
        let l = g.lane(lane);
        let cur_long = l.local_coordinates(position).0;
        let left_long = l.length() - cur_long;
        let mut min_front = MAX_LONG_DIST;
        let mut min_back = MAX_LONG_DIST;
        let mut found_front = false;
        let mut found_back = false;
        for (oi, o) in objs.iter().enumerate() {
            if o.owner == Some(me) {
                continue;
            }
            let (dx, dy) = (o.pos[0] - position[0], o.pos[1] - position[1]);
            if dx * dx + dy * dy > SURROUNDING_RADIUS * SURROUNDING_RADIUS {
                continue;
            }
            if o.lane == lane {
                let long = o.s - cur_long;
                if min_front > long && long > 0.0 {
                    min_front = long;
                    fb.front[i] = Some(oi);
                    found_front = true;
                }
                if long < 0.0 && long.abs() < min_back {
                    min_back = long.abs();
                    fb.back[i] = Some(oi);
                    found_back = true;
                }
            } else if !found_front && g.is_previous(lane, o.lane) {
                let long = o.s + left_long;
                if min_front > long && long > 0.0 {
                    min_front = long;
                    fb.front[i] = Some(oi);
                }
            } else if !found_back && g.is_previous(o.lane, lane) {
                let long = g.lane(o.lane).length() - o.s + cur_long;
                if min_back > long {
                    min_back = long;
                    fb.back[i] = Some(oi);
                }
            }
        }
        fb.front_dist[i] = Some(min_front);
        fb.back_dist[i] = Some(min_back);
    }
    fb
}

/// `IDMPolicy.move_to_next_road`: keeps the routing target lane on the current route road.
fn move_to_next_road(g: &LaneGraph, v: &mut TrafficVehicle) -> bool {
    let current = v.current_lanes(g);
    let Some(target) = v.routing_target else {
        v.routing_target = Some(v.lane);
        return current.contains(&v.lane);
    };
    if !current.contains(&target) {
        for &l in current {
            if g.is_previous(target, l) || g.has_connection(target, l) {
                v.routing_target = Some(l);
                return true;
            }
        }
        false
    } else if current.contains(&v.lane) && target != v.lane {
        v.routing_target = Some(v.lane);
        v.overtake_timer = v.rng.randint(0, LANE_CHANGE_FREQ / 2);
        true
    } else {
        true
    }
}

/// `IDMPolicy.lane_change_policy`: returns (front object, its distance, lane to steer to).
fn lane_change_policy(
    g: &LaneGraph,
    v: &mut TrafficVehicle,
    me: usize,
    objs: &[Obj],
) -> (Option<usize>, f64, LaneId) {
    let current = v.current_lanes(g);
    let target = v.routing_target.unwrap_or(v.lane);
    let idx = g.lane_pos(target);
    let lanes = [
        if idx > 0 {
            current.get(idx - 1).copied()
        } else {
            None
        },
        Some(target),
        current.get(idx + 1).copied(),
    ];
    let position = v.vehicle.state().position;
    let fb = front_back(g, objs, me, lanes, position);
    let mut available: Vec<usize> = (0..current.len()).collect();
    let next = v.next_lanes(g);
    let diff = next.map_or(0, |n| current.len() as i64 - n.len() as i64);
    let speed = |o: Option<usize>| o.map(|i| objs[i].speed_kmh);
    if diff > 0 {
        let next = next.unwrap_or(&[]);
        let range: Vec<usize> = if !next.is_empty() && g.is_previous(current[0], next[0]) {
            (0..next.len()).collect()
        } else {
            (diff as usize..current.len()).collect()
        };
        available = range.clone();
        if !range.contains(&idx) {
            let last = range.last().copied().unwrap_or(0);
            if idx > last {
                if dist(fb.back_dist[0]) < SAFE_LANE_CHANGE_DISTANCE || dist(fb.front_dist[0]) < 5.0
                {
                    v.target_speed = CREEP_SPEED;
                    return (fb.front[1], dist(fb.front_dist[1]), target);
                }
                v.target_speed = NORMAL_SPEED;
                return (fb.front[0], dist(fb.front_dist[0]), current[idx - 1]);
            } else {
                if dist(fb.back_dist[2]) < SAFE_LANE_CHANGE_DISTANCE || dist(fb.front_dist[2]) < 5.0
                {
                    v.target_speed = CREEP_SPEED;
                    return (fb.front[1], dist(fb.front_dist[1]), target);
                }
                v.target_speed = NORMAL_SPEED;
                return (fb.front[2], dist(fb.front_dist[2]), current[idx + 1]);
            }
        }
    }
    let my_speed = v.vehicle.state().speed_kmh();
    if (my_speed - NORMAL_SPEED).abs() > 3.0
        && fb.front[1].is_some()
        && (speed(fb.front[1]).unwrap_or(0.0) - NORMAL_SPEED).abs() > 3.0
        && v.overtake_timer > LANE_CHANGE_FREQ
    {
        let side_speed = |i: usize| -> Option<f64> {
            if fb.front[i].is_some() {
                speed(fb.front[i])
            } else if fb.front_dist[i].is_some()
                && dist(fb.front_dist[i]) > SAFE_LANE_CHANGE_DISTANCE
                && dist(fb.back_dist[i]) > SAFE_LANE_CHANGE_DISTANCE
            {
                Some(IDM_MAX_SPEED)
            } else {
                None
            }
        };
        let right = side_speed(2);
        let front = speed(fb.front[1]).unwrap_or(IDM_MAX_SPEED);
        let left = side_speed(0);
        let pos = current.iter().position(|&l| l == target).unwrap_or(idx) as i64;
        if let Some(ls) = left {
            if ls - front > LANE_CHANGE_SPEED_INCREASE {
                let e = pos - 1;
                if e >= 0 && available.contains(&(e as usize)) {
                    return (fb.front[0], dist(fb.front_dist[0]), current[e as usize]);
                }
            }
        }
        if let Some(rs) = right {
            if rs - front > LANE_CHANGE_SPEED_INCREASE {
                let e = pos + 1;
                if e >= 0 && available.contains(&(e as usize)) {
                    return (fb.front[2], dist(fb.front_dist[2]), current[e as usize]);
                }
            }
        }
    }
    v.target_speed = NORMAL_SPEED;
    v.overtake_timer += 1;
    (fb.front[1], dist(fb.front_dist[1]), target)
}

/// `IDMPolicy.act`: [steering, acceleration] for vehicle `me`.
pub(super) fn act(g: &LaneGraph, v: &mut TrafficVehicle, me: usize, objs: &[Obj]) -> [f64; 2] {
    let success = move_to_next_road(g, v);
    let (front, front_dist, steer_lane) = if success {
        lane_change_policy(g, v, me, objs)
    } else {
        let target = v.routing_target.unwrap_or(v.lane);
        let fb = front_back(
            g,
            objs,
            me,
            [None, Some(target), None],
            v.vehicle.state().position,
        );
        (fb.front[1], dist(fb.front_dist[1]), target)
    };
    let st = v.vehicle.state().clone();
    // Steering: heading PID on the lane heading 1 m ahead plus lateral PID.
    let lane = g.lane(steer_lane);
    let (long, lat) = lane.local_coordinates(st.position);
    let lane_heading = lane.heading_at(long + 1.0);
    let mut steering = v.heading_pid.update(-wrap_to_pi(lane_heading - st.heading));
    steering += v.lateral_pid.update(-lat);
    // IDM acceleration, km/h.
    let speed = st.speed_kmh().max(0.0);
    let target = if v.target_speed == 0.0 {
        1e-2
    } else {
        v.target_speed
    };
    let mut acc = 1.0 - (speed / target).powf(IDM_DELTA);
    if let Some(fi) = front {
        let f = &objs[fi];
        let (hs, hc) = st.heading.sin_cos();
        let dv =
            (st.velocity[0] * 3.6 - f.vel_kmh[0]) * hc + (st.velocity[1] * 3.6 - f.vel_kmh[1]) * hs;
        let d_star = DISTANCE_WANTED + speed * TIME_WANTED + speed * dv / (2.0 * IDM_DECEL.sqrt());
        let d = if front_dist.abs() > 1e-2 {
            front_dist
        } else {
            1e-2_f64.copysign(front_dist)
        };
        acc -= (d_star / d).powi(2);
    }
    [clip1(steering), clip1(acc)]
}

fn clip1(x: f64) -> f64 {
    if x.is_nan() {
        0.0
    } else {
        x.clamp(-1.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use crate::metadrive::accidents::{Accidents, StaticKind};
    use crate::metadrive::network::{LaneIndex, RoadId};
    use crate::metadrive::traffic::test_support::*;
    use crate::metadrive::traffic::*;

    #[test]
    fn free_road_speed_approaches_idm_target() {
        let net = straight_network(2000.0);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("a", "b"), &[(1, 0.0)], 7);
        let ego_lane = LaneIndex::new("a", "b", 1);
        let mut speeds = Vec::new();
        for _ in 0..400 {
            t.step(&ego_at(5.0, 3.5, 0.0, &ego_lane));
            speeds.push(t.vehicles()[0].vehicle.state().speed_kmh());
        }
        let v = &t.vehicles()[0];
        assert_eq!(v.state, TrafficState::Driving);
        let last = speeds[speeds.len() - 1];
        assert!((27.0..=31.0).contains(&last), "free-road speed {last} km/h");
        // It stays in its lane centre.
        let (_, lat) = t
            .graph
            .lane(v.lane)
            .local_coordinates(v.vehicle.state().position);
        assert!(lat.abs() < 0.05, "lateral offset {lat}");
        assert_eq!(t.graph.lane_index(v.lane), &LaneIndex::new("b", "c", 1));
    }

    #[test]
    fn stops_behind_a_stopped_car_without_collision() {
        // One lane: with free neighbouring lanes IDM overtakes a stopped car (as upstream).
        let net = straight_network_lanes(500.0, 1);
        let mut t = Traffic::none(&net);
        // Group 0 (triggers last: never here) holds a parked car at s = 150.
        push(&mut t, RoadId::new("x", "y"), &[(0, 150.0)], 1);
        // Group 1 (triggers first) holds the follower at s = 0.
        push(&mut t, RoadId::new("a", "b"), &[(0, 0.0)], 2);
        let ego_lane = LaneIndex::new("a", "b", 0);
        let mut min_gap = f64::MAX;
        for _ in 0..600 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
            assert!(!any_overlap(&t));
            let d = t.vehicles()[0].vehicle.state().position[0]
                - t.vehicles()[1].vehicle.state().position[0];
            min_gap = min_gap.min(d);
        }
        let follower = &t.vehicles()[1];
        assert_eq!(t.vehicles()[0].state, TrafficState::Parked);
        assert!(
            follower.vehicle.state().speed_kmh() < 0.5,
            "still moving: {}",
            follower.vehicle.state().speed_kmh()
        );
        // IDM's jam distance is 10 m centre to centre; the car stops a little short of it.
        assert!(
            (7.0..=12.5).contains(&min_gap),
            "stopped at centre distance {min_gap}"
        );
    }

    #[test]
    fn follows_a_slower_leader_without_collision() {
        let net = straight_network(2000.0);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("b", "c"), &[(1, 0.0)], 3);
        // The ego drives 40 m ahead in the same lane at a steady 15 km/h.
        let ego_lane = LaneIndex::new("b", "c", 1);
        let mut ego_x = 90.0;
        let v_ego = 15.0 / 3.6;
        let mut min_gap = f64::MAX;
        for _ in 0..600 {
            t.step(&ego_at(ego_x, 3.5, v_ego, &ego_lane));
            ego_x += v_ego * 0.1;
            let car = t.vehicles()[0].vehicle.state();
            min_gap = min_gap.min(ego_x - car.position[0]);
        }
        let car = t.vehicles()[0].vehicle.state();
        // Speeds differ by more than 3 km/h from 30 but the other lanes are free: it may pass.
        let passed = car.position[0] > ego_x;
        let lane = t.vehicles()[0].lane_id();
        if !passed {
            assert!(min_gap > 8.0, "came within {min_gap} m");
            assert!(car.speed_kmh() < 17.0, "follower speed {}", car.speed_kmh());
        } else {
            assert_ne!(t.graph.lane_pos(lane), 1, "passed in the leader's lane");
        }
    }

    #[test]
    fn overtakes_a_stopped_car_when_the_next_lane_is_free() {
        let net = straight_network(500.0);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("x", "y"), &[(1, 150.0)], 1);
        push(&mut t, RoadId::new("a", "b"), &[(1, 0.0)], 2);
        let ego_lane = LaneIndex::new("a", "b", 0);
        for _ in 0..400 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
            assert!(!any_overlap(&t));
        }
        let v = &t.vehicles()[1];
        assert!(
            v.vehicle.state().position[0] > 200.0 + 10.0,
            "at {:?}",
            v.vehicle.state().position
        );
        assert_ne!(t.graph.lane_pos(v.lane_id()), 1);
    }

    #[test]
    fn static_objects_in_the_lane_stop_the_car() {
        let net = straight_network_lanes(500.0, 1);
        let mut t = Traffic::none(&net);
        push(&mut t, RoadId::new("a", "b"), &[(0, 0.0)], 8);
        let mut acc = Accidents::none();
        let lane = LaneIndex::new("b", "c", 0);
        acc.objects
            .push(crate::metadrive::accidents::StaticObject::new(
                StaticKind::Barrier,
                [200.0, 7.0],
                0.0,
                lane.clone(),
            ));
        t.set_accidents(&acc);
        let ego_lane = LaneIndex::new("a", "b", 0);
        for _ in 0..600 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
        }
        let car = t.vehicles()[0].vehicle.state();
        assert!(car.position[0] < 200.0 - 5.0, "car at {}", car.position[0]);
        assert!(car.speed_kmh() < 0.5);
    }

    #[test]
    fn busy_road_has_no_overlaps() {
        let net = straight_network(1500.0);
        let mut t = Traffic::none(&net);
        let cars: Vec<(usize, f64)> = (0..12)
            .map(|k| (k % 3, 20.0 * (k / 3) as f64 + 3.0 * (k % 3) as f64))
            .collect();
        push(&mut t, RoadId::new("a", "b"), &cars, 100);
        let ego_lane = LaneIndex::new("a", "b", 0);
        for step in 0..800 {
            t.step(&ego_at(5.0, 7.0, 0.0, &ego_lane));
            assert!(!any_overlap(&t), "overlap at step {step}");
        }
        assert_eq!(t.present_count(), 12);
        assert_eq!(t.contacts(), 0, "IDM alone kept them apart");
    }
}
