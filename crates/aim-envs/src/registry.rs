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

/// The family of an environment: which simulator it is, with its layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// A MiniGrid layout (discrete actions, image observations).
    MiniGrid(MiniGridConfig),
    /// A driving scenario (continuous actions, lidar-state observations).
    MetaDrive(Drive),
}

/// The driving scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drive {
    /// `SafeMetaDriveEnv` with the AIM train and test splits.
    Safe,
    /// The paper's toy scenario: one map, no splits.
    Toy,
}

/// What the registry knows about one id: its family, whether it has scenario splits, its
/// experts, and the options the AIM experiments train and evaluate with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvSpec {
    pub id: &'static str,
    pub family: Family,
    /// The experts that can stand in for the human (see [`crate::expert`]); the first is the
    /// default.
    pub experts: &'static [&'static str],
}

const MINIGRID_EXPERTS: &[&str] = &["bfs"];
const METADRIVE_EXPERTS: &[&str] = &["planner", "ppo", "ppo-sampled"];

const fn multiroom(id: &'static str, min_rooms: usize, max_rooms: usize, max_room_size: usize) -> EnvSpec {
    EnvSpec { id, family: Family::MiniGrid(MiniGridConfig::MultiRoom { min_rooms, max_rooms, max_room_size }), experts: MINIGRID_EXPERTS }
}

/// Every registered environment.
pub const SPECS: &[EnvSpec] = &[
    multiroom("MiniGrid-MultiRoom-N2-S4-v0", 2, 2, 4),
    // Upstream's legacy registration really has 6 rooms.
    multiroom("MiniGrid-MultiRoom-N4-S5-v0", 6, 6, 5),
    multiroom("MiniGrid-MultiRoom-N4-S5-v1", 4, 4, 5),
    multiroom("MiniGrid-MultiRoom-N6-v0", 6, 6, 10),
    multiroom("MiniGrid-MultiRoom-N6-S6-v0", 6, 6, 6),
    EnvSpec { id: "MiniGrid-FourRooms-v0", family: Family::MiniGrid(MiniGridConfig::FourRooms), experts: MINIGRID_EXPERTS },
    EnvSpec { id: "MetaDrive-Safe-v0", family: Family::MetaDrive(Drive::Safe), experts: METADRIVE_EXPERTS },
    EnvSpec { id: "MetaDrive-Toy-v0", family: Family::MetaDrive(Drive::Toy), experts: METADRIVE_EXPERTS },
];

impl EnvSpec {
    /// Whether this is a driving environment.
    pub fn is_metadrive(&self) -> bool {
        matches!(self.family, Family::MetaDrive(_))
    }

    /// Whether the environment has train and test scenario splits.
    pub fn has_splits(&self) -> bool {
        self.family == Family::MetaDrive(Drive::Safe)
    }

    /// The expert used when none is named.
    pub fn default_expert(&self) -> &'static str {
        self.experts[0]
    }

    /// The options the AIM experiments train with: MiniGrid with the paper's four actions,
    /// MetaDrive on the train split.
    pub fn train_options(&self) -> MakeOptions {
        match self.family {
            Family::MiniGrid(_) => MakeOptions { actions: ActionSet::Paper, ..MakeOptions::default() },
            Family::MetaDrive(_) => MakeOptions { split: self.has_splits().then_some(Split::Train), ..MakeOptions::default() },
        }
    }

    /// The options the AIM experiments evaluate with: as for training, but MetaDrive on the
    /// held-out test split.
    pub fn eval_options(&self) -> MakeOptions {
        MakeOptions { split: self.has_splits().then_some(Split::Test), ..self.train_options() }
    }

    /// The first seed of the scenarios `options` select (0 where the environment has none):
    /// episodes of `aim expert eval` start there.
    pub fn first_scenario_seed(&self, options: &MakeOptions) -> u64 {
        match (self.family, options.scenario_seeds, options.split) {
            (Family::MetaDrive(_), Some((first, _)), _) => first,
            (Family::MetaDrive(Drive::Safe), None, split) => split.unwrap_or(Split::Train).range().0,
            _ => 0,
        }
    }
}

/// The spec registered under `id`, or an error listing the known ids.
pub fn spec(id: &str) -> Result<&'static EnvSpec, EnvError> {
    SPECS.iter().find(|s| s.id == id).ok_or_else(|| unknown_id(id))
}

/// Every registered id.
pub fn ids() -> Vec<&'static str> {
    SPECS.iter().map(|s| s.id).collect()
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

impl std::str::FromStr for ActionSet {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "full" => Ok(ActionSet::Full),
            "paper" => Ok(ActionSet::Paper),
            _ => Err(format!("unknown action set `{s}`: expected `paper` (left, right, forward, toggle) or `full` (MiniGrid's seven)")),
        }
    }
}

/// Options of [`make_with`]. The defaults are upstream's (MiniGrid's seven actions, MetaDrive's
/// train split); [`EnvSpec::train_options`] and [`EnvSpec::eval_options`] give the AIM
/// experiments'.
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
    /// MetaDrive: build the ramps along their road instead of upstream's geometry, whose
    /// out-ramp crosses the road unless it heads along +x (`MapConfig::ramp_fix`). Off by
    /// default: upstream's maps, the paper's. Not with a scenario file (recorded maps are
    /// upstream's).
    #[serde(default)]
    pub ramp_fix: bool,
    /// MetaDrive: `out_of_route_done` (upstream's option, off by default as upstream): out of
    /// road when off every lane or off the route (the ego's centre beyond the current route
    /// road's left or right edge), the continuous-line and sidewalk tests then skipped as
    /// upstream's `_is_out_of_road` does. The AIM authors' expert-training env sets it.
    #[serde(default)]
    pub out_of_route_done: bool,
    /// MetaDrive, with `out_of_route_done`: the sidewalk ends an episode too (the AIM authors'
    /// `HumanInTheLoopEnv`: off every lane, on the sidewalk or off the route).
    #[serde(default)]
    pub sidewalk_done: bool,
    /// MetaDrive: steps before truncation instead of the default (1500; the toy scenario 1000).
    #[serde(default)]
    pub horizon: Option<usize>,
}

impl Default for MakeOptions {
    fn default() -> Self {
        Self { actions: ActionSet::Full, frame_stack: 1, split: None, scenarios: None, with_others: false, scenario_seeds: None, traffic_density: None, ramp_fix: false, out_of_route_done: false, sidewalk_done: false, horizon: None }
    }
}

/// Creates the environment registered under `id`.
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    make_with(id, &MakeOptions::default())
}

/// Creates the environment registered under `id`, wrapped as `options` say.
pub fn make_with(id: &str, options: &MakeOptions) -> Result<Box<dyn Env>, EnvError> {
    let spec = spec(id)?;
    match spec.family {
        Family::MetaDrive(_) => make_metadrive(id, options).map(|e| Box::new(e) as Box<dyn Env>),
        Family::MiniGrid(config) => {
            let bad = |why: String| EnvError::InvalidConfig { what: id.to_string(), why };
            if options.split.is_some() || options.scenarios.is_some() || options.with_others || options.scenario_seeds.is_some() || options.traffic_density.is_some() || options.ramp_fix {
                return Err(bad("scenario splits, scenario files and seeds, traffic, the ramp fix and the 275-float observation are MetaDrive options".into()));
            }
            if options.out_of_route_done || options.sidewalk_done || options.horizon.is_some() {
                return Err(bad("out_of_route_done, sidewalk_done and horizon are MetaDrive options (a MiniGrid layout has its own step limit)".into()));
            }
            let mut env: Box<dyn Env> = Box::new(MiniGrid::new(id, config)?);
            if options.actions == ActionSet::Paper {
                env = Box::new(DiscreteSubset::new(env, PAPER_ACTIONS.to_vec())?);
            }
            if options.frame_stack != 1 {
                env = Box::new(FrameStack::new(env, options.frame_stack)?);
            }
            Ok(env)
        }
    }
}

/// Creates a driving environment (`MetaDrive-Safe-v0` or `MetaDrive-Toy-v0`) as `options` say.
pub fn make_metadrive(id: &str, options: &MakeOptions) -> Result<MetaDrive, EnvError> {
    let bad = |why: String| EnvError::InvalidConfig { what: id.to_string(), why };
    let Family::MetaDrive(drive) = spec(id)?.family else {
        return Err(bad("not a driving environment".into()));
    };
    if options.actions != ActionSet::Full || options.frame_stack != 1 {
        return Err(bad("the action set and frame stacking are MiniGrid options".into()));
    }
    let mut cfg = match drive {
        Drive::Toy => {
            if options.split.is_some() || options.scenarios.is_some() {
                return Err(bad("the toy scenario has one map: no split or scenario file".into()));
            }
            DriveConfig::toy()
        }
        Drive::Safe => DriveConfig::safe(options.split.unwrap_or(Split::Train)),
    };
    if options.ramp_fix {
        if let Some(path) = &options.scenarios {
            return Err(bad(format!("the ramp fix changes the maps, and the scenario file `{path}` holds upstream's: give the ramp fix or a scenario file, not both")));
        }
        cfg.map.ramp_fix = true;
    }
    if let Some(path) = &options.scenarios {
        let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read scenario file `{path}`: {e}")))?;
        let map = load_scenarios(&text).map_err(|e| bad(format!("scenario file `{path}`: {e}")))?;
        if map.is_empty() {
            return Err(bad(format!("scenario file `{path}` holds no scenarios (expected an object keyed by seed)")));
        }
        cfg.source = ScenarioSource::Recorded(std::sync::Arc::new(map));
    }
    if options.with_others {
        cfg.obs = ObsLayout::WithOthers275;
    }
    if let Some((first, last)) = options.scenario_seeds {
        if drive == Drive::Toy {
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
    if let Some(h) = options.horizon {
        if h == 0 {
            return Err(bad("horizon 0: an episode needs at least 1 step".into()));
        }
        cfg.horizon = h;
    }
    cfg.out_of_route_done = options.out_of_route_done;
    if options.sidewalk_done && !options.out_of_route_done {
        return Err(bad("sidewalk_done refines out_of_route_done (without it the sidewalk ends an episode already): set out_of_route_done too".into()));
    }
    cfg.sidewalk_done = options.sidewalk_done;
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
