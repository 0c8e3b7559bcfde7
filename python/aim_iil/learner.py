"""AIM and the baselines driven from Python, with any Gymnasium environment and any expert.

    import aim_iil
    learner = aim_iil.Learner("aim", out="runs/py-aim", env_id="MiniGrid-MultiRoom-N6-S6-v0",
                              env=env, seed=0, budget=2000)
    summary = learner.learn(env, expert)      # expert: a callable obs -> action (a person...)

The run directory is `aim train`'s: `config.toml`, `metrics.csv`, `best.safetensors`,
`last.safetensors`, `summary.json` and `state/` (resume with `Learner.resume(out, env=env)`;
`aim eval`, `aim report` and `aim train --resume` read it where `env_id` is a registered id).

`learn` is this loop, which a caller may write out to put a person, a robot or a real simulator
in it (the expert is asked only where the agent asks):

    obs, _ = env.reset(seed=learner.next_episode_seed()); learner.begin_episode(obs)
    while True:
        if learner.evaluation_due(): learner.record_evaluation(aim_iil.evaluate(learner, eval_env))
        if learner.done(): break
        a_r, asks = learner.propose()
        action = learner.act(expert(obs) if asks else None)
        obs, reward, terminated, truncated, info = env.step(action)
        learner.observe(obs, terminated, truncated, success=...)
        if terminated or truncated: (reset and begin_episode)
    summary = learner.finish()
"""

from __future__ import annotations

import json
import math
from typing import Any, Callable, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native

__all__ = ["Learner", "MiniGridBFS", "PaperActions", "Policy", "evaluate", "success_of", "train"]


def _config(method: str, env_id: str, seed: int, budget: Optional[int], config: Optional[dict], expert: Optional[str] = None) -> str:
    c = dict(config or {})
    if expert is not None:
        c.setdefault("expert", expert)
    c["method"] = method
    c["seed"] = int(seed)
    if budget is not None:
        c["budget"] = int(budget)
    env = dict(c.get("env") or {})
    env["id"] = env_id
    c["env"] = env
    return json.dumps(c)


def train(method: str, env_id: str, out: str, *, seed: int = 0, budget: Optional[int] = None, config: Optional[dict] = None) -> dict:
    """`aim train` from Python: the native loop with the registry's environment and simulated
    expert. `config` holds any other keys of a TOML config (`{"eval_every": 50, "aim":
    {"delta": 0.05}}`). Returns the summary."""
    return json.loads(_native.train(_config(method, env_id, seed, budget, config), str(out)))


def _image_space(space: spaces.Space) -> Optional[spaces.Box]:
    if isinstance(space, spaces.Dict) and "image" in space.spaces:
        space = space.spaces["image"]
    if isinstance(space, spaces.Box) and len(space.shape) == 3 and space.shape[:2] == (7, 7):
        return space
    return None


def _spaces_of(obs_space: spaces.Space, act_space: spaces.Space) -> tuple:
    """The learner's spaces (obs_dim, grid_channels, n_actions, act_dim) of Gymnasium spaces."""
    image = _image_space(obs_space)
    if image is not None and isinstance(act_space, spaces.Discrete):
        c = int(image.shape[2])
        return (49 * c, c, int(act_space.n), 1)
    if isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1 and isinstance(act_space, spaces.Box) and len(act_space.shape) == 1:
        return (int(obs_space.shape[0]), None, None, int(act_space.shape[0]))
    raise ValueError(
        f"unsupported spaces: observation {obs_space}, action {act_space} (a 7x7xC image, alone or "
        "as a Dict's `image`, with Discrete actions; or a 1-D Box with a 1-D Box of actions)"
    )


def _obs(obs: Any) -> Any:
    """The array the learner reads: MiniGrid dicts give their `image`."""
    if isinstance(obs, dict):
        if "image" not in obs:
            raise ValueError(f"observation dict with keys {sorted(obs)}: the learner reads `image`")
        obs = obs["image"]
    arr = np.ascontiguousarray(obs)
    # Images stay as they are (a uint8 image is expected, never cast); vectors become float32.
    return arr if arr.ndim == 3 or arr.dtype == np.float32 else arr.astype(np.float32)


def success_of(reward: float, terminated: bool, info: dict) -> bool:
    """A step's task success: `info["success"]` (aim's environments), `info["arrive_dest"]`
    (MetaDrive), else MiniGrid's rule: terminated with a positive reward."""
    if "success" in info:
        return bool(info["success"])
    if "arrive_dest" in info:
        return bool(info["arrive_dest"])
    return bool(terminated and reward > 0)


class Learner:
    """One training run of `method` (`aim`, `bc`, `hg-dagger`, `ensemble-dagger`,
    `thrifty-dagger`, `pvp`, `aim-no-td`, `aim-reward`) in the directory `out`.

    `env_id`: a registered id (`aim_iil.ids()`) takes that environment's hyperparameters (the
    paper's) and its config is readable by `aim eval` / `aim report`; the `env` given to `learn`
    must then have its spaces (checked). Any other name is an external environment: give `env`
    (or `observation_space` and `action_space`) for its spaces. `config`: further keys of a
    TOML config as a dict."""

    def __init__(
        self,
        method: str,
        out: str,
        *,
        env_id: Optional[str] = None,
        env: Optional[gym.Env] = None,
        observation_space: Optional[spaces.Space] = None,
        action_space: Optional[spaces.Space] = None,
        seed: int = 0,
        budget: Optional[int] = None,
        config: Optional[dict] = None,
        _native_learner: Any = None,
    ):
        if _native_learner is not None:
            self._l = _native_learner
            return
        gym_spaces = self._gym_spaces(env, observation_space, action_space)
        if env_id is None:
            spec = getattr(env, "spec", None)
            env_id = getattr(spec, "id", None)
            if env_id is None:
                raise ValueError("name the environment: give env_id (or an env made by gymnasium.make)")
        external = _spaces_of(*gym_spaces) if gym_spaces else None
        # A registered id resolves natively (its spaces checked against `external`); any other
        # name needs the spaces.
        # The expert is the caller's (config.toml says so: `aim train --resume` then refuses).
        self._l = _native.Learner.start(_config(method, env_id, seed, budget, config, expert="external:python"), str(out), external)

    @staticmethod
    def _gym_spaces(env, observation_space, action_space):
        if env is not None:
            return (env.observation_space, env.action_space)
        if observation_space is not None and action_space is not None:
            return (observation_space, action_space)
        return None

    def _check_spaces(self, gym_spaces) -> None:
        got = _spaces_of(*gym_spaces)
        if tuple(got) != tuple(self._l.spaces):
            raise ValueError(f"the environment's spaces (obs_dim, channels, n_actions, act_dim) = {got} do not fit the run's {tuple(self._l.spaces)}")

    @classmethod
    def resume(cls, out: str, *, env: Optional[gym.Env] = None, observation_space=None, action_space=None) -> "Learner":
        """Continues the run in `out` from its last saved state (at the end of an episode with
        an evaluation), with a new episode. An external environment's spaces must be given."""
        gym_spaces = cls._gym_spaces(env, observation_space, action_space)
        native = _native.Learner.resume(str(out), _spaces_of(*gym_spaces) if gym_spaces else None)
        return cls("", out, _native_learner=native)

    # The step protocol (module docs).
    def done(self) -> bool:
        return self._l.done()

    def next_episode_seed(self) -> int:
        return self._l.next_episode_seed()

    def begin_episode(self, obs) -> None:
        self._l.begin_episode(_obs(obs))

    def evaluation_due(self) -> bool:
        return self._l.evaluation_due()

    def record_evaluation(self, figures: dict) -> None:
        self._l.record_evaluation(dict(figures))

    def propose(self):
        """(a_r, asks): the agent's action at the current state, and whether it asks for help."""
        return self._l.propose()

    def act(self, a_h=None):
        """The gate, with the expert's action where the agent asked; the action to execute."""
        return self._l.act(a_h)

    def observe(self, obs, terminated: bool, truncated: bool, success: bool = False) -> None:
        self._l.observe(_obs(obs), bool(terminated), bool(truncated), bool(success))

    def finish(self) -> dict:
        return json.loads(self._l.finish())

    def predict(self, obs):
        """The agent's greedy action (pi_r, or the method's ensemble)."""
        return self._l.predict(_obs(obs))

    @property
    def counters(self) -> dict:
        return self._l.counters()

    @property
    def config_toml(self) -> str:
        return self._l.config_toml

    def gate_values(self) -> dict:
        return dict(self._l.gate_values())

    def learn(
        self,
        env: gym.Env,
        expert: Callable[[Any], Any],
        eval_env: Optional[gym.Env] = None,
        *,
        success: Callable[[float, bool, dict], bool] = success_of,
        on_step: Optional[Callable[[dict], Any]] = None,
    ) -> dict:
        """Trains to the end of the budget: `expert(obs)` is called only where the agent asks
        (and on every step of a human-gated method). Evaluates on `eval_env` (default `env`) at
        the configured seeds. `on_step(counters)` after each step; returning False stops (resume
        later with `Learner.resume`). Returns the summary."""
        eval_env = env if eval_env is None else eval_env
        self._check_spaces((env.observation_space, env.action_space))
        obs = None
        while True:
            if obs is None and not self.done():
                obs, _ = env.reset(seed=self.next_episode_seed())
                self.begin_episode(obs)
            if self.evaluation_due():
                self.record_evaluation(evaluate(self, eval_env, seeds=self._l.eval_plan(), success=success))
            if self.done():
                return self.finish()
            _, asks = self.propose()
            a_h = None
            if asks:
                try:
                    a_h = expert(obs)
                except Exception as e:
                    raise RuntimeError(f"the expert raised at step {self.counters['total_steps']}: {e!r}") from e
                if a_h is None:
                    raise ValueError("the expert returned None: it was asked for an action")
            action = self.act(a_h)
            obs, reward, terminated, truncated, info = env.step(action)
            self.observe(obs, terminated, truncated, success(reward, terminated, info))
            if terminated or truncated:
                obs = None
            if on_step is not None and on_step(self.counters) is False:
                return {}


class Policy:
    """A run's checkpoint (`best` or `last`), from `aim train`, `aim sweep` or a `Learner`, loaded
    to act: `Policy(run_dir).predict(obs)`. An external environment's spaces must be given
    (`env=`, or `observation_space` and `action_space`). `aim_iil.evaluate` takes it too."""

    def __init__(self, run_dir: str, checkpoint: str = "best", *, env: Optional[gym.Env] = None, observation_space=None, action_space=None):
        gym_spaces = Learner._gym_spaces(env, observation_space, action_space)
        self._p = _native.Policy(str(run_dir), checkpoint, _spaces_of(*gym_spaces) if gym_spaces else None)

    def predict(self, obs):
        return self._p.predict(_obs(obs))


def evaluate(learner: "Learner | Policy", env: gym.Env, episodes: int = 50, seed_start: int = 0, *, seeds: "list[tuple[int, int]] | None" = None, success: Callable[[float, bool, dict], bool] = success_of) -> dict:
    """The agent alone, greedily, on episodes seeded `seed_start..` (the native evaluation), or
    on `seeds`, `(seed, times)` pairs, an episode counted `times` times (a run's evaluation
    plan, `eval_draw_from`): success rate, mean return, length and cost, and on driving
    environments the route completion and crash rate."""
    succ = ret = length = cost = 0.0
    route, crashes, driving = 0.0, 0, False
    if seeds is None:
        seeds = [(seed_start + i, 1) for i in range(episodes)]
    episodes = sum(k for _, k in seeds)
    for seed, k in seeds:
        obs, _ = env.reset(seed=seed)
        crashed = False
        while True:
            obs, reward, terminated, truncated, info = env.step(learner.predict(obs))
            ret += k * float(reward)
            cost += k * float(info.get("cost", 0.0))
            length += k
            succ += k * success(reward, terminated, info)
            if "route_completion" in info:
                driving = True
                crashed |= bool(info.get("crash_vehicle", False) or info.get("crash_object", False))
            if terminated or truncated:
                if driving:
                    route += k * float(info.get("route_completion", 0.0))
                crashes += k * crashed
                break
    n = max(episodes, 1)
    out = {"episodes": episodes, "success_rate": succ / n, "mean_return": ret / n, "mean_length": length / n, "mean_cost": cost / n}
    if driving:
        out["route_completion"] = route / n
        out["crash_rate"] = crashes / n
    for k, v in out.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"evaluation figure `{k}` is {v}")
    return out


class PaperActions(gym.ActionWrapper):
    """The AIM paper's four MiniGrid actions (left, right, forward, toggle) on an env with
    MiniGrid's seven: what aim's `actions = "paper"` is."""

    ACTIONS = (0, 1, 2, 5)

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.action_space = spaces.Discrete(4)

    def action(self, action):
        return self.ACTIONS[int(action)]


class MiniGridBFS:
    """aim's BFS expert on a `minigrid` package environment (it reads the full state, as a
    human who sees everything): `expert(obs)` gives the first action of a shortest plan from
    the env's current state, in the env's action space (`paper`: the four actions of
    `PaperActions`; `full`: MiniGrid's seven)."""

    def __init__(self, env: gym.Env, actions: str = "paper"):
        if actions not in ("paper", "full"):
            raise ValueError(f"actions: expected `paper` or `full`, got {actions!r}")
        self.env = env
        self.actions = actions

    def __call__(self, obs=None):
        u = self.env.unwrapped
        a = _native.minigrid_bfs(np.ascontiguousarray(u.grid.encode(), dtype=np.uint8), tuple(int(x) for x in u.agent_pos), int(u.agent_dir))
        if a is None:
            raise RuntimeError("the goal cannot be reached from this state")
        return PaperActions.ACTIONS.index(a) if self.actions == "paper" else a
