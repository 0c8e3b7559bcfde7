//! A native driving environment faithful to MetaDrive's safety benchmark
//! (`metadrive-simulator` 0.4.3, `SafeMetaDriveEnv`, `LidarStateObservation`).
//!
//! Layout:
//! - [`random_state`]: numpy's legacy `RandomState` (MT19937) and gym's `hash_seed`, bit-exact.
//! - [`lane`]: straight and circular lanes in longitudinal/lateral coordinates, line types.
//! - [`network`]: the road network (roads between nodes, lanes per road) and route finding.
//! - [`blocks`]: the block vocabulary (I, S, C, r, R, X, T, O) and their sockets.
//! - [`map`]: procedural maps from a seed (MetaDrive's BIG algorithm) and maps loaded from JSON.
//! - `fixture_json`: the readers of the fixture JSON that maps, accidents and traffic load from.
//! - [`vehicle`]: vehicle dynamics at 0.1 s per step, calibrated to MetaDrive's Bullet behaviour.
//! - [`geometry`] and [`lidar`]: footprints, overlaps, and the 240-ray lidar.
//! - [`bullet`]: what MetaDrive's Bullet contact and ray tests see (the collision body one physics
//!   step ahead of the reported pose, margins, contact thresholds), for out_of_road, crash_object
//!   and lane localisation; [`gjk`]: Bullet 2.84's GJK query, which decides contacts with cones and
//!   warning triangles near the threshold.
//! - [`traffic`] and [`accidents`]: IDM traffic in Trigger mode, accident scenes.
//! - [`navigation`]: localisation, checkpoints, route completion.
//! - [`observation`]: the 259- and 275-float observation layouts (`LidarStateObservation`).
//! - [`env`]: the environment (`MetaDrive-Safe-v0`, `MetaDrive-Toy-v0`).
//! - [`ppo_expert`]: MetaDrive's own PPO expert (weights shipped with the crate).

pub mod accidents;
pub mod blocks;
pub mod bullet;
pub mod env;
mod fixture_json;
pub mod geometry;
pub mod gjk;
pub mod lane;
pub mod lidar;
pub mod map;
pub mod navigation;
pub mod network;
pub mod observation;
pub mod planner;
pub mod ppo_expert;
pub mod random_state;
pub mod render;
pub mod traffic;
pub mod vehicle;
