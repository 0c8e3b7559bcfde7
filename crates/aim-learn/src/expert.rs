//! Experts: stand-ins for the human who teaches the agent.
//!
//! An expert answers "what would you do now" at any step, whether or not it is in control: the
//! gate needs its answer to decide on takeovers, and the analyses need it everywhere. Experts may
//! read the full state of the environment (through [`Env::unwrapped`]), as a human watching the
//! scene would.
//!
//! The simulated human of human-gated methods takes over when its action differs from the
//! agent's, `f(a_r, a_h) = 1` (paper Eq. 2, label `expeq`); see [`crate::gate::action_differs`].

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

/// The default expert of an environment.
pub fn make_expert(env: &dyn Env, actions: ActionSet) -> Result<Box<dyn Expert>, ExpertError> {
    if env.unwrapped().downcast_ref::<MiniGrid>().is_some() {
        Ok(Box::new(MiniGridExpert::new(actions)))
    } else {
        Err(ExpertError::Unsupported(env.id().to_string()))
    }
}
