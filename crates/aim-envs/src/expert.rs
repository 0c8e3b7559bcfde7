//! Experts: stand-ins for the human who teaches the agent.
//!
//! An expert answers "what would you do now" at any step, whether or not it is in control: the
//! gate needs its answer to decide on takeovers, and the analyses need it everywhere. Experts may
//! read the full state of the environment (through [`Env::unwrapped`]), as a human watching the
//! scene would. They need no neural-network crate, so they live beside the environments.
//!
//! | name | environments | what |
//! |---|---|---|
//! | `bfs` | MiniGrid | optimal breadth-first search over the true state |
//! | `planner` | MetaDrive | privileged route-following planner (the default on MetaDrive) |
//! | `ppo` | MetaDrive | MetaDrive's own PPO expert, deterministic (the mean action) |
//! | `ppo-sampled` | MetaDrive | the same expert, sampling its Gaussian with its own seeded generator |
//!
//! Which names an environment accepts, and its default, come from its [`EnvSpec`]
//! ([`crate::registry`]).

use crate::metadrive::env::MetaDrive;
use crate::metadrive::planner::Planner;
use crate::metadrive::ppo_expert::PpoExpert;
use crate::metadrive::random_state::RandomState;
use crate::minigrid::{BfsExpert, MiniGrid, PAPER_ACTIONS};
use crate::registry::{self, EnvSpec, Family};
use crate::{Action, Env, Observation, Space};

/// Why an expert has no answer.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExpertError {
    #[error("no expert for `{0}`")]
    Unsupported(String),
    #[error("the expert finds no way to the goal from this state")]
    NoPlan,
    #[error("unknown expert `{name}` for `{env}`: expected one of {known}")]
    Unknown { name: String, env: String, known: String },
    #[error(transparent)]
    Env(#[from] crate::EnvError),
}

/// An expert policy that can be asked at every step.
pub trait Expert: Send {
    /// A short name for reports (`bfs`, `ppo`, `planner`).
    fn name(&self) -> &str;
    /// The expert's action in the current state of `env`, whose last observation is `obs`.
    fn act(&mut self, env: &dyn Env, obs: &Observation) -> Result<Action, ExpertError>;
}

/// Every expert name there is (each environment accepts those of its [`EnvSpec::experts`]).
pub const EXPERT_NAMES: &[&str] = &["bfs", "planner", "ppo", "ppo-sampled"];

/// The expert called `name` (`None`: the environment's default, [`EnvSpec::default_expert`])
/// for `env`, or an error saying which experts the environment has. `seed` seeds the experts
/// that draw random numbers (`ppo-sampled`).
pub fn make_expert(env: &dyn Env, name: Option<&str>, seed: u64) -> Result<Box<dyn Expert>, ExpertError> {
    let spec: &EnvSpec = registry::spec(env.id())?;
    let name = name.unwrap_or(spec.default_expert());
    if !spec.experts.contains(&name) {
        return Err(ExpertError::Unknown { name: name.to_string(), env: env.id().to_string(), known: spec.experts.join(", ") });
    }
    Ok(match (spec.family, name) {
        (Family::MiniGrid(_), "bfs") => Box::new(MiniGridExpert::for_space(&env.action_space())),
        (Family::MetaDrive(_), "planner") => Box::new(PlannerExpert::new()),
        (Family::MetaDrive(_), "ppo") => Box::new(MetaDrivePpoExpert::deterministic()),
        // numpy's legacy RandomState takes a 32-bit seed.
        (Family::MetaDrive(_), "ppo-sampled") => Box::new(MetaDrivePpoExpert::sampled(seed as u32)),
        _ => unreachable!("the registry lists `{name}` for `{}`", env.id()),
    })
}

/// The optimal MiniGrid expert (breadth-first search over the true state), answering in the
/// environment's action space: the full seven actions, or the paper's four.
pub struct MiniGridExpert {
    bfs: BfsExpert,
    /// Position of each MiniGrid action in the environment's action space.
    to_env: [Option<usize>; 7],
}

impl MiniGridExpert {
    /// For an environment whose action space is `Discrete(7)` (MiniGrid's own) or `Discrete(4)`
    /// (the paper's four, [`PAPER_ACTIONS`]).
    pub fn for_space(space: &Space) -> Self {
        let mut to_env = [None; 7];
        match space {
            Space::Discrete { n } if *n == PAPER_ACTIONS.len() => {
                for (i, &a) in PAPER_ACTIONS.iter().enumerate() {
                    to_env[a] = Some(i);
                }
            }
            _ => (0..7).for_each(|i| to_env[i] = Some(i)),
        }
        Self { bfs: BfsExpert::new(), to_env }
    }
}

impl Expert for MiniGridExpert {
    fn name(&self) -> &str {
        "bfs"
    }

    fn act(&mut self, env: &dyn Env, _obs: &Observation) -> Result<Action, ExpertError> {
        let grid: &MiniGrid = env.unwrapped().downcast_ref().ok_or_else(|| ExpertError::Unsupported(env.id().to_string()))?;
        let a = self.bfs.act(grid).ok_or(ExpertError::NoPlan)?;
        // The search only uses left, right, forward and toggle, which every action set exposes.
        Ok(Action::Discrete(self.to_env[a as usize].expect("BFS actions are in every action set")))
    }
}

/// MetaDrive's own PPO expert (the policy shipped with the simulator), reading the 275-float
/// observation with the 4 nearest vehicles whatever the agent observes. Deterministic (the mean,
/// clipped) or sampled from its Gaussian with its own seeded generator.
pub struct MetaDrivePpoExpert {
    ppo: PpoExpert,
    sampled: Option<RandomState>,
}

impl MetaDrivePpoExpert {
    /// The deterministic expert.
    pub fn deterministic() -> Self {
        Self { ppo: PpoExpert::new(), sampled: None }
    }

    /// The sampling expert, its draws seeded with `seed`.
    pub fn sampled(seed: u32) -> Self {
        Self { ppo: PpoExpert::new(), sampled: Some(RandomState::new(seed)) }
    }
}

impl Expert for MetaDrivePpoExpert {
    fn name(&self) -> &str {
        if self.sampled.is_some() {
            "ppo-sampled"
        } else {
            "ppo"
        }
    }

    fn act(&mut self, env: &dyn Env, _obs: &Observation) -> Result<Action, ExpertError> {
        let md: &MetaDrive = env.unwrapped().downcast_ref().ok_or_else(|| ExpertError::Unsupported(env.id().to_string()))?;
        let x = md.expert_observation();
        let a = match &mut self.sampled {
            None => self.ppo.act_deterministic(&x),
            Some(rng) => self.ppo.act_sampled(&x, &mut || rng.standard_normal()),
        };
        Ok(Action::Continuous(a.to_vec()))
    }
}

/// The privileged planner expert of the driving environment: it reads the true state (lanes,
/// objects, traffic) and drives the route (lane choice around obstacles, smooth steering,
/// IDM-like speed); see [`crate::metadrive::planner`].
#[derive(Default)]
pub struct PlannerExpert {
    planner: Planner,
}

impl PlannerExpert {
    pub fn new() -> Self {
        Self::default()
    }
}

impl Expert for PlannerExpert {
    fn name(&self) -> &str {
        "planner"
    }

    fn act(&mut self, env: &dyn Env, _obs: &Observation) -> Result<Action, ExpertError> {
        let md: &MetaDrive = env.unwrapped().downcast_ref().ok_or_else(|| ExpertError::Unsupported(env.id().to_string()))?;
        Ok(Action::Continuous(self.planner.act(md).to_vec()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_spec_names_known_experts_and_each_builds() {
        for spec in registry::SPECS {
            let env = registry::make_with(spec.id, &spec.train_options()).unwrap();
            for name in spec.experts {
                assert!(EXPERT_NAMES.contains(name), "{}: {name}", spec.id);
                assert_eq!(make_expert(&*env, Some(name), 0).unwrap().name(), *name);
            }
            assert_eq!(make_expert(&*env, None, 0).unwrap().name(), spec.default_expert());
        }
    }

    #[test]
    fn an_unknown_or_foreign_expert_is_named_with_the_known_ones() {
        let env = registry::make("MiniGrid-MultiRoom-N2-S4-v0").unwrap();
        let e = make_expert(&*env, Some("planner"), 0).err().unwrap().to_string();
        assert!(e.contains("unknown expert `planner`") && e.contains("bfs"), "{e}");
    }

    #[test]
    fn the_bfs_expert_answers_in_the_environments_action_set() {
        for options in [registry::MakeOptions::default(), registry::spec("MiniGrid-MultiRoom-N2-S4-v0").unwrap().train_options()] {
            let mut env = registry::make_with("MiniGrid-MultiRoom-N2-S4-v0", &options).unwrap();
            let mut expert = make_expert(&*env, None, 0).unwrap();
            let (obs, _) = env.reset(Some(3));
            let a = expert.act(&*env, &obs).unwrap();
            assert!(env.action_space().contains(&a), "{a:?} in {}", env.action_space());
        }
    }
}
