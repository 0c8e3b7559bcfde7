//! Experts: stand-ins for the human who teaches the agent.
//!
//! An expert answers "what would you do now" at any step, whether or not it is in control: the
//! gate needs its answer to decide on takeovers, and the analyses need it everywhere. Experts may
//! read the full state of the environment (through [`Env::unwrapped`]), as a human watching the
//! scene would.
//!
//! The simulated human of human-gated methods takes over when its action differs from the
//! agent's, `f(a_r, a_h) = 1` (paper Eq. 2, label `expeq`); see [`crate::gate::action_differs`].

use aim_envs::metadrive::env::MetaDrive;
use aim_envs::metadrive::planner::Planner;
use aim_envs::metadrive::ppo_expert::PpoExpert;
use aim_envs::metadrive::random_state::RandomState;
use aim_envs::minigrid::{BfsExpert, MiniGrid};
use aim_envs::registry::ActionSet;
use aim_envs::{Action, Env, Observation};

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
}

/// An expert policy that can be asked at every step.
pub trait Expert: Send {
    /// A short name for reports (`bfs`, `ppo`, `planner`).
    fn name(&self) -> &'static str;
    /// The expert's action in the current state of `env`, whose last observation is `obs`.
    fn act(&mut self, env: &dyn Env, obs: &Observation) -> Result<Action, ExpertError>;
}

/// The optimal MiniGrid expert (breadth-first search over the true state), answering in the
/// environment's action space: the full seven actions, or the paper's four.
pub struct MiniGridExpert {
    bfs: BfsExpert,
    /// Position of each MiniGrid action in the environment's action space.
    to_env: [Option<usize>; 7],
}

impl MiniGridExpert {
    pub fn new(actions: ActionSet) -> Self {
        let mut to_env = [None; 7];
        match actions {
            ActionSet::Full => (0..7).for_each(|i| to_env[i] = Some(i)),
            ActionSet::Paper => {
                for (i, &a) in aim_envs::minigrid::PAPER_ACTIONS.iter().enumerate() {
                    to_env[a] = Some(i);
                }
            }
        }
        Self { bfs: BfsExpert::new(), to_env }
    }
}

impl Expert for MiniGridExpert {
    fn name(&self) -> &'static str {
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
    fn name(&self) -> &'static str {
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
/// IDM-like speed); see `aim_envs::metadrive::planner`.
pub struct PlannerExpert {
    planner: Planner,
}

impl PlannerExpert {
    pub fn new() -> Self {
        Self { planner: Planner::default() }
    }
}

impl Default for PlannerExpert {
    fn default() -> Self {
        Self::new()
    }
}

impl Expert for PlannerExpert {
    fn name(&self) -> &'static str {
        "planner"
    }

    fn act(&mut self, env: &dyn Env, _obs: &Observation) -> Result<Action, ExpertError> {
        let md: &MetaDrive = env.unwrapped().downcast_ref().ok_or_else(|| ExpertError::Unsupported(env.id().to_string()))?;
        Ok(Action::Continuous(self.planner.act(md).to_vec()))
    }
}

/// The experts there are, by name.
pub const EXPERT_NAMES: &[&str] = &["bfs", "planner", "ppo", "ppo-sampled"];

/// The default expert of an environment: BFS on MiniGrid, the planner on MetaDrive (the better
/// of the two driving experts: success 0.84 on the test maps against the PPO expert's 0.56).
pub fn make_expert(env: &dyn Env, actions: ActionSet) -> Result<Box<dyn Expert>, ExpertError> {
    make_named_expert(env, actions, None)
}

/// The expert called `name` (see [`EXPERT_NAMES`]; `None`: the environment's default) for
/// `env`, or an error saying which experts the environment has.
pub fn make_named_expert(env: &dyn Env, actions: ActionSet, name: Option<&str>) -> Result<Box<dyn Expert>, ExpertError> {
    let any = env.unwrapped();
    if any.downcast_ref::<MiniGrid>().is_some() {
        return match name {
            None | Some("bfs") => Ok(Box::new(MiniGridExpert::new(actions))),
            Some(other) => Err(ExpertError::Unknown { name: other.to_string(), env: env.id().to_string(), known: "bfs".into() }),
        };
    }
    if any.downcast_ref::<MetaDrive>().is_some() {
        return match name {
            None | Some("planner") => Ok(Box::new(PlannerExpert::new())),
            Some("ppo") => Ok(Box::new(MetaDrivePpoExpert::deterministic())),
            Some("ppo-sampled") => Ok(Box::new(MetaDrivePpoExpert::sampled(0))),
            Some(other) => Err(ExpertError::Unknown { name: other.to_string(), env: env.id().to_string(), known: "planner, ppo, ppo-sampled".into() }),
        };
    }
    Err(ExpertError::Unsupported(env.id().to_string()))
}
