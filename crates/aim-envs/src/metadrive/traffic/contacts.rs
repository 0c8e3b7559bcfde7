//! Contacts between vehicles: where lanes merge or cross, Bullet pushes touching cars apart
//! upstream; here overlapping footprints are separated and their approach speed removed.

use super::{TrafficState, TrafficVehicle};
use crate::metadrive::geometry::{OrientedBox, Vec2};
use crate::metadrive::vehicle::Vehicle;

/// Minimum translation separating two overlapping boxes: the unit normal pointing from `a` to
/// `b` and the penetration depth along it (separating-axis test on the four box axes); `None`
/// when they do not overlap.
fn box_penetration(a: &OrientedBox, b: &OrientedBox) -> Option<(Vec2, f64)> {
    let d = b.center - a.center;
    let (au, av) = a.axes();
    let (bu, bv) = b.axes();
    let (ahl, ahw) = a.half_extents();
    let (bhl, bhw) = b.half_extents();
    let mut best: Option<(Vec2, f64)> = None;
    for axis in [au, av, bu, bv] {
        let ra = ahl * au.dot(axis).abs() + ahw * av.dot(axis).abs();
        let rb = bhl * bu.dot(axis).abs() + bhw * bv.dot(axis).abs();
        let dist = d.dot(axis);
        let depth = ra + rb - dist.abs();
        if depth <= 0.0 {
            return None;
        }
        if best.is_none_or(|(_, bd)| depth < bd) {
            let n = if dist >= 0.0 { axis } else { -axis };
            best = Some((n, depth));
        }
    }
    best
}

/// Extra separation added when pushing overlapping vehicles apart, metres.
const CONTACT_SLOP: f64 = 1e-3;

/// The contact response between two overlapping vehicles (Bullet pushes them apart upstream,
/// e.g. where lanes merge or cross), shared by traffic and the ego: `a` (footprint `fa`) and `b`
/// (footprint `fb`) are separated along the minimum-translation axis in proportion to their
/// inverse masses, and their approach speed along it is removed by an inelastic impulse at their
/// centres. `b = None` is an immovable body (a broken-down car). Returns whether they touched.
pub fn push_apart(a: &mut Vehicle, fa: &OrientedBox, b: Option<&mut Vehicle>, fb: &OrientedBox) -> bool {
    let r = fa.bounding_radius() + fb.bounding_radius();
    if (fb.center - fa.center).norm_sq() > r * r {
        return false;
    }
    let Some((nrm, depth)) = box_penetration(fa, fb) else {
        return false;
    };
    let depth = depth + CONTACT_SLOP;
    let wa = 1.0 / a.params().mass;
    let wb = b.as_ref().map_or(0.0, |b| 1.0 / b.params().mass);
    let share_a = wa / (wa + wb);
    a.translate([-nrm.x * depth * share_a, -nrm.y * depth * share_a]);
    let va = Vec2::from(a.state().velocity);
    let vb = b.as_ref().map_or(Vec2::ZERO, |b| Vec2::from(b.state().velocity));
    let approach = (va - vb).dot(nrm);
    let jn = approach / (wa + wb);
    if approach > 0.0 {
        a.apply_impulse([-nrm.x * jn, -nrm.y * jn], [fa.center.x, fa.center.y]);
    }
    if let Some(b) = b {
        b.translate([nrm.x * depth * (1.0 - share_a), nrm.y * depth * (1.0 - share_a)]);
        if approach > 0.0 {
            b.apply_impulse([nrm.x * jn, nrm.y * jn], [fb.center.x, fb.center.y]);
        }
    }
    true
}

/// Contacts among traffic vehicles ([`push_apart`]); broken-down vehicles (`blockers`) are
/// immovable, and parked pairs are left alone.
pub(super) fn resolve_contacts(vehicles: &mut [TrafficVehicle], blockers: &[OrientedBox]) -> u64 {
    let n = vehicles.len();
    let mut contacts = 0;
    for i in 0..n {
        if vehicles[i].state == TrafficState::Removed {
            continue;
        }
        for j in i + 1..n {
            if vehicles[j].state == TrafficState::Removed
                || (vehicles[i].state == TrafficState::Parked && vehicles[j].state == TrafficState::Parked)
            {
                continue;
            }
            let (fa, fb) = (vehicles[i].footprint(), vehicles[j].footprint());
            let (head, tail) = vehicles.split_at_mut(j);
            contacts += push_apart(&mut head[i].vehicle, &fa, Some(&mut tail[0].vehicle), &fb) as u64;
        }
        if vehicles[i].state != TrafficState::Driving {
            continue;
        }
        for b in blockers {
            let fa = vehicles[i].footprint();
            contacts += push_apart(&mut vehicles[i].vehicle, &fa, None, b) as u64;
        }
    }
    contacts
}

#[cfg(test)]
mod tests {
    use crate::metadrive::accidents::Accidents;
    use crate::metadrive::map::Map;
    use crate::metadrive::network::RoadId;
    use crate::metadrive::random_state::RandomState;
    use crate::metadrive::traffic::test_support::*;
    use crate::metadrive::traffic::*;

    #[test]
    fn recorded_traffic_drives_on_its_map() {
        // Trigger everything on a recorded map and drive 300 steps: cars follow their routes,
        // leave at dead ends, never overlap.
        let file = fixture("safe_maps_seed1000-1049.json");
        let mut rng = RandomState::new(0);
        let mut overlaps = 0;
        let mut removed = 0;
        let mut total = 0;
        let mut contacts = 0;
        for (seed, entry) in seeds(&file).into_iter().take(20) {
            let map = Map::from_fixture_json(entry).expect("map");
            let goals = TrafficGoals::from_blocks(&map.blocks, seed);
            let mut t =
                Traffic::from_fixture_json(&map.network, entry, &goals, &mut rng).expect("traffic");
            let acc = Accidents::from_fixture_json(entry).expect("objects");
            t.set_accidents(&acc);
            // Walk the ego over the trigger roads (far away from the traffic).
            let triggers: Vec<RoadId> = t
                .groups()
                .iter()
                .rev()
                .map(|g| g.trigger_road.clone())
                .collect();
            for r in &triggers {
                let lane = r.lane(0);
                t.step(&EgoView {
                    position: [1e6, 1e6],
                    heading: 0.0,
                    velocity: [0.0; 2],
                    lane: Some(&lane),
                });
            }
            assert_eq!(t.pending_groups(), 0, "seed {seed}");
            for _ in 0..300 {
                t.step(&EgoView {
                    position: [1e6, 1e6],
                    heading: 0.0,
                    velocity: [0.0; 2],
                    lane: None,
                });
                if let Some((i, j)) = first_overlap(&t) {
                    if overlaps < 20 {
                        let vi = &t.vehicles()[i];
                        let vj = &t.vehicles()[j];
                        eprintln!(
                            "seed {seed} step {}: {} {:?} {:?} / {} {:?} {:?}",
                            t.steps(),
                            vi.lane(t.graph()),
                            vi.vehicle.state().position,
                            vi.state,
                            vj.lane(t.graph()),
                            vj.vehicle.state().position,
                            vj.state
                        );
                    }
                    overlaps += 1;
                }
            }
            total += t.vehicles().len();
            removed += t.vehicles().len() - t.present_count();
            contacts += t.contacts();
        }
        eprintln!("recorded traffic, 20 maps x 300 steps: {total} cars, {removed} left the map, {contacts} contacts resolved, {overlaps} steps with an overlap after the step");
        // Where lanes merge or cross, IDM does not see the other road's cars and they touch (as
        // upstream, where Bullet pushes them apart); contacts are resolved within the step.
        assert_eq!(overlaps, 0);
    }
}
