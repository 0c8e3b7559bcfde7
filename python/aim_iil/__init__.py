"""aim_iil: the native MiniGrid and MetaDrive environments of `aim` behind Gymnasium's API.

    import gymnasium as gym
    import aim_iil                                   # registers every id as "aim/<id>"
    env = gym.make("aim/MiniGrid-MultiRoom-N6-S6-v0")
    obs, info = env.reset(seed=0)
    expert = aim_iil.Expert(env, "bfs")             # a simulated human
    obs, reward, terminated, truncated, info = env.step(expert.act(env))

    venv = aim_iil.make_vec("MiniGrid-MultiRoom-N6-S6-v0", num_envs=64)   # stepped on Rust threads

Options of `make` (keyword arguments) are those of the Rust `MakeOptions`: `actions`
("full" or "paper", MiniGrid), `frame_stack`, `split` ("train"/"test"), `scenarios`,
`with_others`, `scenario_seeds`, `traffic_density`, `ramp_fix`, `out_of_route_done` (an episode
ends when the car leaves its route, upstream's option), `sidewalk_done` (with it, the sidewalk
ends one too, as in the AIM authors' training env), `horizon` (MetaDrive).
"""

from __future__ import annotations

import json
from typing import Any, Optional

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native

__all__ = ["AimEnv", "AimVectorEnv", "Expert", "Learner", "MiniGridBFS", "PaperActions", "Policy", "evaluate", "ids", "make", "make_vec", "train"]


def ids() -> list[str]:
    """Every registered environment id."""
    return list(_native.ids())


def _space(desc: str) -> spaces.Space:
    d = json.loads(desc)
    if d["kind"] == "discrete":
        return spaces.Discrete(d["n"])
    dtype = np.uint8 if d["dtype"] == "uint8" else np.float32
    return spaces.Box(low=d["low"], high=d["high"], shape=tuple(d["shape"]), dtype=dtype)


def _options(options: dict) -> Optional[str]:
    if not options:
        return None
    fixed = {}
    for k, v in options.items():
        if isinstance(v, tuple):
            v = list(v)
        fixed[k] = v
    return json.dumps(fixed)


class AimEnv(gym.Env):
    """One native environment. MiniGrid observations are dicts of `image` (uint8, x, y, channel)
    and `direction`, as the `minigrid` package's (without its constant `mission` string);
    MetaDrive's are float32 vectors (259 values)."""

    metadata = {"render_modes": []}

    def __init__(self, id: str, **options: Any):
        self._env = _native.Env(id, _options(options))
        obs_desc, act_desc = self._env.spaces()
        image = _space(obs_desc)
        if id.startswith("MiniGrid"):
            self.observation_space = spaces.Dict({"image": image, "direction": spaces.Discrete(4)})
        else:
            self.observation_space = image
        self.action_space = _space(act_desc)
        self.spec_id = id
        self._max_episode_steps = self._env.max_episode_steps

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        if seed is None:
            # Gymnasium's rule: an unseeded reset draws from the env's own generator.
            seed = int(self.np_random.integers(0, 2**62))
        return self._env.reset(seed)

    def step(self, action):
        return self._env.step(action)

    @property
    def native(self):
        """The `_native.Env` behind this wrapper (what `Expert.act` reads)."""
        return self._env


def make(id: str, **options: Any) -> AimEnv:
    """A native environment by id, with options (see the module docs)."""
    return AimEnv(id, **options)


def _unwrap(env) -> "_native.Env":
    e = env
    while not isinstance(e, AimEnv):
        inner = getattr(e, "env", None)
        if inner is None:
            raise TypeError(f"{env!r} is not an aim environment (aim_iil.make or gymnasium.make('aim/...'))")
        e = inner
    return e.native


class Expert:
    """A simulated human acting on an aim environment's current state: `bfs` (MiniGrid),
    `planner`, `ppo`, `ppo-sampled` (MetaDrive), a shipped neural expert (`neural`,
    `neural-paper`, `neural-sampled`), an expert file trained with `aim expert train`, or a
    stable-baselines3 zip (`sb3:FILE.zip` acts as `predict(deterministic=True)`,
    `sb3-sampled:FILE.zip` samples; PPO/A2C MlpPolicy and CnnPolicy, DQN; no torch needed)."""

    def __init__(self, env, name: str, seed: int = 0):
        self._env = _unwrap(env)
        self._expert = _native.Expert(self._env, name, seed)

    def __call__(self, obs):
        """The expert's action on an observation alone (neural experts and expert files, e.g. on
        the real MetaDrive's 259 values); `bfs`, `planner` and `ppo` read the env's state: `act`."""
        if isinstance(obs, dict):
            obs = obs["image"]
        return self._expert.act_obs(self._env, obs)

    @property
    def name(self) -> str:
        return self._expert.name

    def act(self, env):
        """The expert's action in `env`'s current state."""
        return self._expert.act(_unwrap(env))


class AimVectorEnv(gym.vector.VectorEnv):
    """`num_envs` native environments stepped together on Rust threads, without per-step Python
    objects. Same-step autoreset: an environment whose episode ends is reset at once; its row of
    the returned observations is the new episode's first, `info["final_obs"][i]` the last of
    the ended one (rows of ended episodes marked by `info["_final_obs"]`). Observations are
    float32 arrays `[num_envs, *shape]` (MiniGrid: the image)."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP} if hasattr(gym.vector, "AutoresetMode") else {}

    def __init__(self, id: str, num_envs: int, **options: Any):
        self._venv = _native.VecEnv(id, num_envs, _options(options))
        obs_desc, act_desc = self._venv.spaces()
        one_obs = _space(obs_desc)
        self.single_observation_space = spaces.Box(low=float(one_obs.low.min()), high=float(one_obs.high.max()), shape=one_obs.shape, dtype=np.float32)
        self.single_action_space = _space(act_desc)
        self.num_envs = num_envs
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self._shape = (num_envs,) + tuple(one_obs.shape)

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        if seed is None:
            seed = int(np.random.default_rng().integers(0, 2**62))
        obs = self._venv.reset(int(seed))
        return obs.reshape(self._shape), {}

    def step(self, actions):
        if isinstance(self.single_action_space, spaces.Discrete):
            actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        else:
            actions = np.ascontiguousarray(actions, dtype=np.float32)
        obs, rew, term, trunc, final, success, cost = self._venv.step(actions)
        done = term | trunc
        info = {"success": success, "cost": cost}
        if done.any():
            info["final_obs"] = final.reshape(self._shape)
            info["_final_obs"] = done
        return obs.reshape(self._shape), rew, term, trunc, info


def make_vec(id: str, num_envs: int, **options: Any) -> AimVectorEnv:
    """`num_envs` environments of `id` stepped on Rust threads."""
    return AimVectorEnv(id, num_envs, **options)


def _register() -> None:
    for i in ids():
        name = f"aim/{i}"
        if name not in gym.registry:
            gym.register(id=name, entry_point="aim_iil:AimEnv", kwargs={"id": i}, disable_env_checker=True)


_register()

from .learner import Learner, MiniGridBFS, PaperActions, Policy, evaluate, success_of, train  # noqa: E402
