//! Gymnasium-style ids and the environments behind them.
//!
//! | id | what |
//! |---|---|
//! | `MiniGrid-MultiRoom-N2-S4-v0` | 2 rooms of size up to 4 |
//! | `MiniGrid-MultiRoom-N4-S5-v0` | **6** rooms of size up to 5 (legacy upstream registration) |
//! | `MiniGrid-MultiRoom-N4-S5-v1` | 4 rooms of size up to 5 |
//! | `MiniGrid-MultiRoom-N6-v0` | 6 rooms of size up to 10 |
//! | `MiniGrid-MultiRoom-N6-S6-v0` | 6 rooms of size up to 6 (the AIM paper's task; not registered upstream) |
//! | `MiniGrid-FourRooms-v0` | four rooms, 19x19 |
//! | `MetaDrive-Safe-v0` | MetaDrive's safety benchmark (`SafeMetaDriveEnv`): train split seeds 100-149, test split 1000-1049 |
//! | `MetaDrive-Toy-v0` | the paper's toy scenario: a curve, a straight with cones and a roadblock, a curve; no traffic |

use crate::metadrive::env::{load_scenarios, DriveConfig, MetaDrive, ObsLayout, ScenarioSource, Split};
use crate::minigrid::{MiniGrid, MiniGridConfig, PAPER_ACTIONS};
use crate::wrappers::{DiscreteSubset, FrameStack};
use crate::{Env, EnvError};

/// The MiniGrid ids and their configurations.
pub const MINIGRID_IDS: &[(&str, MiniGridConfig)] = &[
    ("MiniGrid-MultiRoom-N2-S4-v0", MiniGridConfig::MultiRoom { min_rooms: 2, max_rooms: 2, max_room_size: 4 }),
    ("MiniGrid-MultiRoom-N4-S5-v0", MiniGridConfig::MultiRoom { min_rooms: 6, max_rooms: 6, max_room_size: 5 }),
    ("MiniGrid-MultiRoom-N4-S5-v1", MiniGridConfig::MultiRoom { min_rooms: 4, max_rooms: 4, max_room_size: 5 }),
    ("MiniGrid-MultiRoom-N6-v0", MiniGridConfig::MultiRoom { min_rooms: 6, max_rooms: 6, max_room_size: 10 }),
    ("MiniGrid-MultiRoom-N6-S6-v0", MiniGridConfig::MultiRoom { min_rooms: 6, max_rooms: 6, max_room_size: 6 }),
    ("MiniGrid-FourRooms-v0", MiniGridConfig::FourRooms),
];

/// The driving ids.
pub const METADRIVE_IDS: &[&str] = &["MetaDrive-Safe-v0", "MetaDrive-Toy-v0"];

/// Every registered id.
pub fn ids() -> Vec<&'static str> {
    MINIGRID_IDS.iter().map(|(id, _)| *id).chain(METADRIVE_IDS.iter().copied()).collect()
}

/// Which actions a MiniGrid environment exposes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ActionSet {
    /// MiniGrid's seven actions (left, right, forward, pickup, drop, toggle, done).
    #[default]
    Full,
    /// The AIM paper's four: left, right, forward, toggle, as `Discrete(4)`.
    Paper,
}

/// Options of [`make_with`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MakeOptions {
    /// MiniGrid: which actions.
    pub actions: ActionSet,
    /// Stack this many observations (1: none).
    pub frame_stack: usize,
    /// MetaDrive: the scenario split (`None`: train).
    #[serde(default)]
    pub split: Option<Split>,
    /// MetaDrive: a scenario file in the fixture format (MetaDrive's exact scenarios for the
    /// seeds it holds; others are generated).
    #[serde(default)]
    pub scenarios: Option<String>,
    /// MetaDrive: the 275-float observation with the 4 nearest vehicles instead of 259 floats.
    #[serde(default)]
    pub with_others: bool,
    /// MetaDrive: scenario seeds `first..=last` instead of the split's.
    #[serde(default)]
    pub scenario_seeds: Option<(u64, u64)>,
    /// MetaDrive: traffic density instead of the default (0.05, see `DriveConfig::safe`).
    #[serde(default)]
    pub traffic_density: Option<f64>,
}

impl Default for MakeOptions {
    fn default() -> Self {
        Self { actions: ActionSet::Full, frame_stack: 1, split: None, scenarios: None, with_others: false, scenario_seeds: None, traffic_density: None }
    }
}

/// Creates the environment registered under `id`.
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    make_with(id, &MakeOptions::default())
}

/// Creates the environment registered under `id`, wrapped as `options` say.
pub fn make_with(id: &str, options: &MakeOptions) -> Result<Box<dyn Env>, EnvError> {
    if METADRIVE_IDS.contains(&id) {
        return make_metadrive(id, options).map(|e| Box::new(e) as Box<dyn Env>);
    }
    let Some((_, config)) = MINIGRID_IDS.iter().find(|(known, _)| *known == id) else {
        return Err(unknown_id(id));
    };
    let mut env: Box<dyn Env> = Box::new(MiniGrid::new(id, *config)?);
    if options.actions == ActionSet::Paper {
        env = Box::new(DiscreteSubset::new(env, PAPER_ACTIONS.to_vec())?);
    }
    if options.frame_stack != 1 {
        env = Box::new(FrameStack::new(env, options.frame_stack)?);
    }
    Ok(env)
}

/// Creates a driving environment (`MetaDrive-Safe-v0` or `MetaDrive-Toy-v0`) as `options` say.
pub fn make_metadrive(id: &str, options: &MakeOptions) -> Result<MetaDrive, EnvError> {
    let bad = |why: String| EnvError::InvalidConfig { what: id.to_string(), why };
    if options.actions != ActionSet::Full || options.frame_stack != 1 {
        return Err(bad("the action set and frame stacking are MiniGrid options".into()));
    }
    let mut cfg = match id {
        "MetaDrive-Toy-v0" => {
            if options.split.is_some() || options.scenarios.is_some() {
                return Err(bad("the toy scenario has one map: no split or scenario file".into()));
            }
            DriveConfig::toy()
        }
        _ => DriveConfig::safe(options.split.unwrap_or(Split::Train)),
    };
    if let Some(path) = &options.scenarios {
        let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read scenario file `{path}`: {e}")))?;
        let map = load_scenarios(&text).map_err(|e| bad(format!("scenario file `{path}`: {e}")))?;
        cfg.source = ScenarioSource::Recorded(std::sync::Arc::new(map));
    }
    if options.with_others {
        cfg.obs = ObsLayout::WithOthers275;
    }
    if let Some((first, last)) = options.scenario_seeds {
        if id == "MetaDrive-Toy-v0" {
            return Err(bad("the toy scenario has one map: no scenario seeds".into()));
        }
        if last < first {
            return Err(bad(format!("scenario seeds {first}-{last}: the last seed is below the first")));
        }
        cfg.start_seed = first;
        cfg.num_scenarios = last - first + 1;
    }
    if let Some(d) = options.traffic_density {
        cfg.traffic_density = d;
    }
    MetaDrive::new(id, cfg)
}

fn unknown_id(id: &str) -> EnvError {
    let known: Vec<String> = ids().into_iter().map(String::from).collect();
    let suggestion = known
        .iter()
        .map(|k| (edit_distance(&id.to_lowercase(), &k.to_lowercase()), k))
        .filter(|(d, _)| *d <= 3)
        .min()
        .map(|(_, k)| k.clone());
    EnvError::UnknownId { id: id.to_string(), known, suggestion }
}

/// Levenshtein distance, for "did you mean" hints.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut cur = vec![i + 1];
        for (j, cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != *cb);
            cur.push(sub.min(prev[j + 1] + 1).min(cur[j] + 1));
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_id_lists_known_ids_and_suggests() {
        let err = make("MiniGrid-MultiRom-N6-S6-v0").err().unwrap();
        let msg = err.to_string();
        assert!(msg.contains("did you mean `MiniGrid-MultiRoom-N6-S6-v0`"), "{msg}");
        assert!(msg.contains("MiniGrid-FourRooms-v0"), "{msg}");
        let msg = make("CartPole-v1").err().unwrap().to_string();
        assert!(!msg.contains("did you mean"), "{msg}");
    }

    #[test]
    fn every_id_builds() {
        for id in ids() {
            let env = make(id).unwrap();
            assert_eq!(env.id(), id);
        }
    }
}
