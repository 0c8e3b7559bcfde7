#!/usr/bin/env python3
"""Make the stable-baselines3 test fixtures of the Rust SB3 zip reader (crates/aim-learn/tests/fixtures/sb3).

Usage: scripts/sb3_fixtures.py [OUT_DIR]   (run through scripts/sb3-fixtures.sh, by hand, never in CI)

For each fixture NAME it trains a tiny seeded policy for a few thousand steps, saves it with
`model.save(OUT/NAME.zip)` and writes OUT/NAME.json.gz: the observations given to `model.predict`
and what SB3 itself answers for them (the deterministic action and the distribution's parameters).
It then writes OUT/LAYOUT.md, the layout of each zip as read back from the files themselves.
Everything runs on the CPU, one thread, seeded (python, numpy, torch, the envs).
"""
import gzip
import io
import json
import os
import pickletools
import random
import sys
import zipfile

import gymnasium as gym
import minigrid
import numpy as np
import stable_baselines3 as sb3
import torch as th
from gymnasium import spaces
from minigrid.wrappers import ImgObsWrapper, RGBImgPartialObsWrapper
from stable_baselines3 import A2C, DQN, PPO
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import set_random_seed

th.set_num_threads(1)
OUT = sys.argv[1] if len(sys.argv) > 1 else "crates/aim-learn/tests/fixtures/sb3"
MINIGRID_ENV = "MiniGrid-MultiRoom-N4-S5-v0"
SEED = 0


# ---------------------------------------------------------------- environments


class MetaDriveShaped(gym.Env):
    """MetaDrive's shapes: obs Box(0, 1, (259,), float32), action Box(-1, 1, (2,), float32).

    Observations are i.i.d. uniform; reward -sum|a - (3 W obs + [0.8, -0.8])| for a fixed random W (rows of
    zero mean), episodes of 64 steps. The target often lies outside [-1, 1], so the means learn to leave it.
    """

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = spaces.Box(0.0, 1.0, (259,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
        w = np.random.default_rng(1234).normal(0.0, 1.0, (2, 259)) / np.sqrt(259.0)
        self.w = (w - w.mean(axis=1, keepdims=True)).astype(np.float32)
        self.t = 0

    def _obs(self):
        self.obs = self.np_random.uniform(0.0, 1.0, 259).astype(np.float32)
        return self.obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        target = 3.0 * (self.w @ self.obs) + np.array([0.8, -0.8])
        reward = -float(np.abs(np.asarray(action) - target).sum())
        self.t += 1
        return self._obs(), reward, False, self.t >= 64, {}


class Box12(gym.Env):
    """obs Box(-inf, inf, (12,), float32) standard normal; action Box([-2, 0], [2, 1], float32).

    Reward -sum|a - target(obs)|, target = [2 tanh(w0.obs), sigmoid(w1.obs)]; episodes of 32 steps.
    """

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = spaces.Box(-np.inf, np.inf, (12,), np.float32)
        self.action_space = spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
        self.w = np.random.default_rng(4321).normal(0.0, 0.5, (2, 12)).astype(np.float32)
        self.t = 0

    def _obs(self):
        self.obs = self.np_random.normal(0.0, 1.0, 12).astype(np.float32)
        return self.obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        z = self.w @ self.obs
        target = np.array([2.0 * np.tanh(z[0]), 1.0 / (1.0 + np.exp(-z[1]))])
        reward = -float(np.abs(np.asarray(action) - target).sum())
        self.t += 1
        return self._obs(), reward, False, self.t >= 32, {}


class NewCellBonus(gym.Wrapper):
    """Training only: +0.1 the first time in an episode that the agent enters a cell (observations unchanged),
    a dense reward so that a couple of thousand steps teach the policy something that depends on the image."""

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self.seen = {tuple(self.unwrapped.agent_pos)}
        return obs, info

    def step(self, action):
        obs, reward, term, trunc, info = self.env.step(action)
        pos = tuple(self.unwrapped.agent_pos)
        if pos not in self.seen:
            self.seen.add(pos)
            reward += 0.1
        return obs, reward, term, trunc, info


def minigrid_env():
    return ImgObsWrapper(gym.make(MINIGRID_ENV))


def minigrid_rgb_env():
    return ImgObsWrapper(RGBImgPartialObsWrapper(gym.make(MINIGRID_ENV)))


class MinigridCNN(BaseFeaturesExtractor):
    """The small CNN of MiniGrid's SB3 tutorial (channels narrowed), for the 7x7x3 image seen channel-first."""

    def __init__(self, observation_space, features_dim=16):
        super().__init__(observation_space, features_dim)
        n = observation_space.shape[0]
        self.cnn = th.nn.Sequential(
            th.nn.Conv2d(n, 8, (2, 2)), th.nn.ReLU(),
            th.nn.Conv2d(8, 16, (2, 2)), th.nn.ReLU(),
            th.nn.Conv2d(16, 16, (2, 2)), th.nn.ReLU(),
            th.nn.Flatten(),
        )
        with th.no_grad():
            n_flatten = self.cnn(th.as_tensor(observation_space.sample()[None]).float()).shape[1]
        self.linear = th.nn.Sequential(th.nn.Linear(n_flatten, features_dim), th.nn.ReLU())

    def forward(self, observations):
        return self.linear(self.cnn(observations))


# ---------------------------------------------------------------- observations to record


def box_env_obs(env, n, seed):
    """n observations from resets and random-action steps of env, seeded."""
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    out = []
    while len(out) < n:
        out.append(obs)
        obs, _, term, trunc, _ = env.step(env.action_space.sample())
        if term or trunc:
            obs, _ = env.reset()
    return out


def minigrid_obs(model, make_env, n, seeds, steps_per_seed, eps=0.5):
    """Distinct observations visited by rollouts of model (epsilon-random) on several env seeds."""
    rng = np.random.default_rng(SEED + 99)
    seen, out = set(), []
    for seed in seeds:
        env = make_env()
        obs, _ = env.reset(seed=seed)
        for _ in range(steps_per_seed):
            key = obs.tobytes()
            if key not in seen:
                seen.add(key)
                out.append(obs)
            if rng.random() < eps:
                a = int(rng.integers(env.action_space.n))
            else:
                a = int(model.predict(obs, deterministic=True)[0])
            obs, _, term, trunc, _ = env.step(a)
            if term or trunc:
                obs, _ = env.reset()
        env.close()
    # spread the picks over all seeds
    idx = np.linspace(0, len(out) - 1, min(n, len(out))).round().astype(int)
    return [out[i] for i in sorted(set(idx.tolist()))]


def random_images(shape, n, seed):
    """n uint8 images uniform over 0..255: inside the observation space, far from what the env shows, so the
    network's activations (and its argmax) vary much more than on MiniGrid's small object codes."""
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n)]


def rollouts_and_random(model, make_env, n_rollout, seeds, steps_per_seed, n_random, shape, random_seed):
    obs = minigrid_obs(model, make_env, n_rollout, seeds=seeds, steps_per_seed=steps_per_seed)
    src = ["rollout"] * len(obs)
    obs += random_images(shape, n_random, random_seed)
    return obs, src + ["random"] * n_random


# ---------------------------------------------------------------- cases


def f32(x):
    """A float32 as the shortest decimal that reads back to it; checked through the decimal -> f64 -> f32 path."""
    x = np.float32(x)
    v = float(str(x))
    assert np.float32(v) == x or (np.isnan(x) and np.isnan(v)), x
    return v


def flat(a):
    """C-order flat list: ints for integer arrays, float32 values as f32() writes them."""
    a = np.asarray(a)
    if a.dtype.kind in "ui":
        return [int(x) for x in a.reshape(-1)]
    return [f32(x) for x in a.astype(np.float32).reshape(-1)]


def cases_box(model, obs_list):
    low, high = model.action_space.low, model.action_space.high
    log_std = model.policy.log_std.detach().cpu().numpy()
    cases, clipped = [], 0
    for obs in obs_list:
        obs_t = model.policy.obs_to_tensor(obs)[0]
        with th.no_grad():
            mean = model.policy.get_distribution(obs_t).distribution.mean.cpu().numpy()[0]
        action = model.predict(obs, deterministic=True)[0]
        want = np.clip(mean, low, high)
        assert action.dtype == np.float32 and np.array_equal(action, want), (action, mean)
        clipped += int(not np.array_equal(mean, want))
        cases.append({"obs": flat(obs), "action": flat(action), "mean": flat(mean), "log_std": flat(log_std)})
    return cases, clipped


def action_logits(policy, obs_t):
    """The action_net output (the unnormalised logits), computed the way ActorCriticPolicy does."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    features = super(ActorCriticPolicy, policy).extract_features(obs_t, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


TIE_GAP = 1e-4  # cases whose two largest logits / q-values lie closer than this are left out


def top2_gap(v):
    v = np.sort(np.asarray(v, np.float64))
    return v[-1] - v[-2]


def cases_discrete(model, obs_list, sources):
    cases, dropped = [], 0
    for obs, source in zip(obs_list, sources, strict=True):
        obs_t = model.policy.obs_to_tensor(obs)[0]
        with th.no_grad():
            logits = action_logits(model.policy, obs_t).cpu().numpy()[0]
            dist = model.policy.get_distribution(obs_t).distribution
            log_probs = dist.logits.cpu().numpy()[0]
            assert np.allclose(th.log_softmax(th.as_tensor(logits), -1).numpy(), log_probs, atol=1e-6)
        action = int(model.predict(obs, deterministic=True)[0])
        assert action == int(np.argmax(log_probs)), (action, logits)
        if top2_gap(logits) < TIE_GAP:
            dropped += 1
            continue
        cases.append({"source": source, "obs": flat(obs), "action": action, "logits": flat(logits),
                      "log_probs": flat(log_probs)})
    return cases, dropped


def cases_dqn(model, obs_list, sources):
    cases, dropped = [], 0
    for obs, source in zip(obs_list, sources, strict=True):
        obs_t = model.policy.obs_to_tensor(obs)[0]
        with th.no_grad():
            q = model.q_net(obs_t).cpu().numpy()[0]
        action = int(model.predict(obs, deterministic=True)[0])
        assert action == int(np.argmax(q)), (action, q)
        if top2_gap(q) < TIE_GAP:
            dropped += 1
            continue
        cases.append({"source": source, "obs": flat(obs), "action": action, "q_values": flat(q)})
    return cases, dropped


def space_json(space):
    if isinstance(space, spaces.Discrete):
        return {"type": "discrete", "n": int(space.n)}
    return {"type": "box", "low": flat(space.low), "high": flat(space.high)}


def write_fixture(name, model, policy, env_desc, obs_shape, obs_dtype, cases, extra=None):
    model.save(os.path.join(OUT, name + ".zip"))
    doc = {
        "name": name,
        "algo": type(model).__name__,
        "policy": policy,
        "sb3_version": sb3.__version__,
        "torch_version": th.__version__,
        "gymnasium_version": gym.__version__,
        "minigrid_version": minigrid.__version__,
        "numpy_version": np.__version__,
        "env": env_desc,
        "obs_shape": list(obs_shape),
        "obs_dtype": obs_dtype,
        "action_space": space_json(model.action_space),
    }
    doc.update(extra or {})
    doc["cases"] = cases
    raw = json.dumps(doc, separators=(",", ":")).encode()
    with open(os.path.join(OUT, name + ".json.gz"), "wb") as f:
        with gzip.GzipFile(filename="", mode="wb", fileobj=f, mtime=0, compresslevel=9) as g:
            g.write(raw)
    print(f"{name}: {len(cases)} cases", flush=True)
    verify(name)


def verify(name):
    """Load the saved zip back with SB3 and check that it answers every recorded case bit for bit the same."""
    with gzip.open(os.path.join(OUT, name + ".json.gz")) as f:
        doc = json.load(f)
    if not doc["cases"]:
        return
    model = {"PPO": PPO, "A2C": A2C, "DQN": DQN}[doc["algo"]].load(os.path.join(OUT, name + ".zip"), device="cpu")
    obs = [np.array(c["obs"], dtype=doc["obs_dtype"]).reshape(doc["obs_shape"]) for c in doc["cases"]]
    if doc["action_space"]["type"] == "box":
        again, _ = cases_box(model, obs)
    elif doc["algo"] == "DQN":
        again, _ = cases_dqn(model, obs, [c["source"] for c in doc["cases"]])
    else:
        again, _ = cases_discrete(model, obs, [c["source"] for c in doc["cases"]])
    assert again == doc["cases"], f"{name}: the loaded zip answers differently"


def seeded(seed=SEED):
    random.seed(seed)
    np.random.seed(seed)
    th.manual_seed(seed)
    set_random_seed(seed)


# ---------------------------------------------------------------- the fixtures


def ppo_mlp_box():
    seeded()
    env = MetaDriveShaped()
    env.reset(seed=SEED)
    # the network is MlpPolicy's default; a shorter rollout and a larger step so 4k steps move the weights
    model = PPO("MlpPolicy", env, seed=SEED, device="cpu", verbose=0, learning_rate=1e-3, n_steps=256)
    model.learn(4096)
    obs = box_env_obs(MetaDriveShaped(), 200, seed=1)
    obs += [o * np.float32(3.0) for o in box_env_obs(MetaDriveShaped(), 100, seed=2)]
    cases, clipped = cases_box(model, obs)
    assert clipped > 0, "no case exercises clipping"
    desc = ("synthetic MetaDrive-shaped env (scripts/sb3_fixtures.py MetaDriveShaped): obs uniform in [0,1]^259; "
            "PPO MlpPolicy defaults but learning_rate=1e-3, n_steps=256; "
            "cases 0-199 from the env, 200-299 env observations times 3 (outside the space, to push means past +-1)")
    write_fixture("ppo_mlp_box", model, "MlpPolicy", desc, (259,), "float32", cases,
                  {"clipped_cases": clipped, "total_timesteps": 4096})


def ppo_mlp_box_noshare():
    seeded()
    env = MetaDriveShaped()
    env.reset(seed=SEED)
    model = PPO("MlpPolicy", env, seed=SEED, device="cpu", verbose=0, learning_rate=1e-3, n_steps=256,
                policy_kwargs=dict(share_features_extractor=False, net_arch=[32, 32]))
    model.learn(2048)
    obs = box_env_obs(MetaDriveShaped(), 30, seed=3)
    obs += [o * np.float32(3.0) for o in box_env_obs(MetaDriveShaped(), 20, seed=4)]
    cases, clipped = cases_box(model, obs)
    desc = ("synthetic MetaDrive-shaped env (MetaDriveShaped), PPO with share_features_extractor=False, "
            "net_arch=[32, 32], learning_rate=1e-3, n_steps=256; cases 0-29 from the env, 30-49 env observations times 3")
    write_fixture("ppo_mlp_box_noshare", model, "MlpPolicy", desc, (259,), "float32", cases,
                  {"clipped_cases": clipped, "total_timesteps": 2048})


def a2c_mlp_box_relu():
    seeded()
    env = Box12()
    env.reset(seed=SEED)
    model = A2C("MlpPolicy", env, seed=SEED, device="cpu", verbose=0,
                policy_kwargs=dict(net_arch=dict(pi=[32, 16], vf=[24]), activation_fn=th.nn.ReLU, log_std_init=-0.5))
    model.learn(4000)
    obs = box_env_obs(Box12(), 200, seed=1)
    obs += [o * np.float32(4.0) for o in box_env_obs(Box12(), 100, seed=2)]
    cases, clipped = cases_box(model, obs)
    assert clipped > 0, "no case exercises clipping"
    desc = ("synthetic env (scripts/sb3_fixtures.py Box12): obs standard normal in R^12, action Box([-2,0],[2,1]); "
            "cases 0-199 from the env, 200-299 env observations times 4")
    write_fixture("a2c_mlp_box_relu", model, "MlpPolicy", desc, (12,), "float32", cases,
                  {"clipped_cases": clipped, "total_timesteps": 4000})


def ppo_mlp_discrete_minigrid():
    seeded()
    env = minigrid_env()
    env.reset(seed=SEED)
    model = PPO("MlpPolicy", env, seed=SEED, device="cpu", verbose=0, n_steps=512, batch_size=64, n_epochs=4)
    model.learn(4096)
    obs, src = rollouts_and_random(model, minigrid_env, 240, range(100, 170), 80, 60, (7, 7, 3), 501)
    cases, dropped = cases_discrete(model, obs, src)
    desc = (f'ImgObsWrapper(gym.make("{MINIGRID_ENV}")): obs (7,7,3) uint8 as the env gives it (channel-last); '
            "distinct observations of epsilon-random (0.5) rollouts of the policy on env seeds 100-169 (source \"rollout\"), then 60 uniform random uint8 images (source \"random\"); near ties left out")
    write_fixture("ppo_mlp_discrete_minigrid", model, "MlpPolicy", desc, (7, 7, 3), "uint8", cases,
                  {"total_timesteps": 4096, "dropped_near_ties": dropped})


def dqn_mlp_minigrid():
    seeded()
    env = minigrid_env()
    env.reset(seed=SEED)
    model = DQN("MlpPolicy", env, seed=SEED, device="cpu", verbose=0, buffer_size=10000, learning_starts=500,
                train_freq=4, target_update_interval=500, batch_size=32)
    model.learn(4000)
    obs, src = rollouts_and_random(model, minigrid_env, 240, range(200, 240), 80, 60, (7, 7, 3), 502)
    cases, dropped = cases_dqn(model, obs, src)
    desc = (f'ImgObsWrapper(gym.make("{MINIGRID_ENV}")): obs (7,7,3) uint8 as the env gives it (channel-last); '
            "distinct observations of epsilon-random (0.5) rollouts of the policy on env seeds 200-239 (source \"rollout\"), then 60 uniform random uint8 images (source \"random\"); near ties left out")
    write_fixture("dqn_mlp_minigrid", model, "MlpPolicy", desc, (7, 7, 3), "uint8", cases,
                  {"exploration_rate": float(model.exploration_rate), "total_timesteps": 4000,
                   "dropped_near_ties": dropped})


def ppo_cnn_minigrid_rgb():
    seeded()
    env = ImgObsWrapper(RGBImgPartialObsWrapper(NewCellBonus(gym.make(MINIGRID_ENV))))
    env.reset(seed=SEED)
    model = PPO("CnnPolicy", env, seed=SEED, device="cpu", verbose=0, n_steps=256, batch_size=64, n_epochs=4,
                learning_rate=1e-3, ent_coef=0.01, policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=64)))
    model.learn(2048)
    obs, src = rollouts_and_random(model, minigrid_rgb_env, 32, range(300, 310), 40, 8, (56, 56, 3), 503)
    cases, dropped = cases_discrete(model, obs, src)
    desc = (f'ImgObsWrapper(RGBImgPartialObsWrapper(gym.make("{MINIGRID_ENV}"))): obs (56,56,3) uint8 '
            "channel-last (trained with NewCellBonus, learning_rate=1e-3, ent_coef=0.01); "
            "distinct observations of epsilon-random (0.5) rollouts on env seeds 300-309 (source \"rollout\"), then 8 uniform random uint8 images (source \"random\"); near ties left out")
    write_fixture("ppo_cnn_minigrid_rgb", model, "CnnPolicy", desc, (56, 56, 3), "uint8", cases,
                  {"total_timesteps": 2048, "dropped_near_ties": dropped})


def dqn_cnn_minigrid_rgb():
    seeded()
    env = minigrid_rgb_env()
    env.reset(seed=SEED)
    model = DQN("CnnPolicy", env, seed=SEED, device="cpu", verbose=0, buffer_size=2000, learning_starts=200,
                train_freq=4, target_update_interval=250, batch_size=32,
                policy_kwargs=dict(features_extractor_kwargs=dict(features_dim=64)))
    model.learn(2000)
    obs, src = rollouts_and_random(model, minigrid_rgb_env, 32, range(400, 410), 40, 8, (56, 56, 3), 504)
    cases, dropped = cases_dqn(model, obs, src)
    desc = (f'ImgObsWrapper(RGBImgPartialObsWrapper(gym.make("{MINIGRID_ENV}"))): obs (56,56,3) uint8 '
            "channel-last; distinct observations of epsilon-random (0.5) rollouts on env seeds 400-409 (source \"rollout\"), then 8 uniform random uint8 images (source \"random\"); near ties left out")
    write_fixture("dqn_cnn_minigrid_rgb", model, "CnnPolicy", desc, (56, 56, 3), "uint8", cases,
                  {"exploration_rate": float(model.exploration_rate), "total_timesteps": 2000,
                   "dropped_near_ties": dropped})


def ppo_custom_extractor():
    seeded()
    env = minigrid_env()
    env.reset(seed=SEED)
    model = PPO("CnnPolicy", env, seed=SEED, device="cpu", verbose=0, n_steps=128, batch_size=64, n_epochs=2,
                policy_kwargs=dict(features_extractor_class=MinigridCNN, features_extractor_kwargs=dict(features_dim=16),
                                   normalize_images=False, net_arch=[16]))
    model.learn(256)
    desc = (f'ImgObsWrapper(gym.make("{MINIGRID_ENV}")) with a custom features_extractor_class '
            "(__main__.MinigridCNN, normalize_images=False): a reader must refuse it; no cases")
    write_fixture("ppo_custom_extractor", model, "CnnPolicy", desc, (7, 7, 3), "uint8", [],
                  {"total_timesteps": 256})


FIXTURES = [ppo_mlp_box, ppo_mlp_box_noshare, a2c_mlp_box_relu, ppo_mlp_discrete_minigrid, dqn_mlp_minigrid,
            ppo_cnn_minigrid_rgb, dqn_cnn_minigrid_rgb, ppo_custom_extractor]


# ---------------------------------------------------------------- LAYOUT.md


OPCODES_SEEN = set()


def pickle_globals(raw):
    """A pickle's protocol, its GLOBAL / STACK_GLOBAL references (module.name) and its count of persistent ids."""
    found, pushed, memo, proto, pids = [], [], {}, None, 0
    for op, arg, _ in pickletools.genops(raw):
        OPCODES_SEEN.add(op.name)
        if op.name == "PROTO":
            proto = arg
        elif op.name == "GLOBAL":
            found.append(arg.replace(" ", "."))
        elif op.name == "STACK_GLOBAL":
            found.append(".".join(str(x) for x in pushed[-2:]))
        elif op.name in ("BINPERSID", "PERSID"):
            pids += 1
        if op.name.endswith("UNICODE") or op.name.endswith("STRING"):
            pushed.append(arg)
        elif op.name == "MEMOIZE":
            memo[len(memo)] = pushed[-1] if pushed else None
        elif op.name in ("BINPUT", "LONG_BINPUT", "PUT"):
            memo[arg] = pushed[-1] if pushed else None
        elif op.name in ("BINGET", "LONG_BINGET", "GET"):
            pushed.append(memo.get(arg))
    return proto, sorted(set(found)), pids


def state_dict_records(raw):
    """For each key of a torch.save'd state_dict pickle: its persistent id and _rebuild_tensor_v2 arguments.

    Read with a bare Unpickler (no torch), as a reader without torch would."""
    import pickle

    class Rec(pickle.Unpickler):
        def persistent_load(self, pid):
            return tuple(p if isinstance(p, (str, int)) else f"{p.__module__}.{p.__name__}" for p in pid)

        def find_class(self, module, name):
            if (module, name) == ("torch._utils", "_rebuild_tensor_v2"):
                return lambda storage, offset, size, stride, requires_grad, hooks, *rest: dict(
                    storage=storage, offset=offset, size=tuple(size), stride=tuple(stride), requires_grad=requires_grad)
            if (module, name) == ("collections", "OrderedDict"):
                return super().find_class(module, name)
            if module == "torch":
                return type(name, (), {"__module__": "torch"})
            raise pickle.UnpicklingError(f"unexpected global {module}.{name}")

    obj = Rec(io.BytesIO(raw)).load()
    return obj, getattr(obj, "_metadata", None)


def strip_serialized(v):
    if isinstance(v, dict):
        return {k: x for k, x in v.items() if k != ":serialized:"}
    return v


def layout_of(path):
    lines = []
    name = os.path.basename(path)
    with zipfile.ZipFile(path) as z:
        lines.append(f"## {name}\n")
        lines.append("Outer zip entries (name, uncompressed bytes, compression):\n")
        for info in z.infolist():
            comp = {0: "stored", 8: "deflated"}.get(info.compress_type, info.compress_type)
            lines.append(f"- `{info.filename}` {info.file_size} B, {comp}")
        data = json.loads(z.read("data"))
        lines.append("\n`data` top-level keys (in file order): " + ", ".join(f"`{k}`" for k in data) + "\n")
        for key in ("observation_space", "action_space", "policy_class", "policy_kwargs"):
            lines.append(f"`data[\"{key}\"]` minus `:serialized:`:\n")
            lines.append("```json\n" + json.dumps(strip_serialized(data.get(key)), indent=4) + "\n```\n")
        for key in ("observation_space", "action_space", "policy_class", "policy_kwargs"):
            v = data.get(key)
            if isinstance(v, dict) and ":serialized:" in v:
                import base64
                proto, globs, _ = pickle_globals(base64.b64decode(v[":serialized:"]))
                lines.append(f"`data[\"{key}\"][\":serialized:\"]` is a cloudpickle (protocol {proto}) whose globals are "
                             + ", ".join(f"`{g}`" for g in globs) + "\n")
        pth = z.read("policy.pth")
        with zipfile.ZipFile(io.BytesIO(pth)) as inner:
            names = inner.namelist()
            lines.append("`policy.pth` (itself a zip, torch.save format) entries (name, bytes, compression, "
                         "offset of the data in policy.pth):\n")
            for info in inner.infolist():
                comp = {0: "stored", 8: "deflated"}.get(info.compress_type, info.compress_type)
                # the data starts after the local header: 30 bytes + name + extra field
                extra_len = int.from_bytes(pth[info.header_offset + 28:info.header_offset + 30], "little")
                start = info.header_offset + 30 + len(info.filename.encode()) + extra_len
                lines.append(f"- `{info.filename}` {info.file_size} B, {comp}, data at {start}")
            prefix = names[0].split("/")[0]
            small = {n: inner.read(n) for n in names if inner.getinfo(n).file_size <= 64 and not n.startswith(prefix + "/data/")}
            lines.append("\nSmall entries' contents: " + ", ".join(f"`{n}` = `{v!r}`" for n, v in small.items()) + "\n")
            pkl = inner.read(prefix + "/data.pkl")
            OPCODES_SEEN.clear()
            proto, globs, npid = pickle_globals(pkl)
            opcodes = sorted(OPCODES_SEEN)
            lines.append(f"`{prefix}/data.pkl`: pickle protocol {proto}, globals " + ", ".join(f"`{g}`" for g in globs)
                         + f", {npid} persistent ids (BINPERSID), each a tuple `('storage', <torch.XStorage global>, "
                         f"<key: name of the file {prefix}/data/<key>>, <location>, <numel>)`, the tensor built by "
                         "`_rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad, backward_hooks)`. "
                         "The state_dict is an OrderedDict; its `_metadata` attribute (set by BUILD) holds the modules' versions. "
                         "Opcodes used: " + ", ".join(f"`{o}`" for o in opcodes) + ".\n")
            recs, _ = state_dict_records(pkl)
        sd = th.load(io.BytesIO(pth), map_location="cpu", weights_only=True)
        assert list(sd) == list(recs)
        lines.append("`policy.pth` state_dict, in order (key, dtype, shape, storage entry, storage numel, "
                     "storage offset, stride):\n")
        owner = {}
        for k, r in recs.items():
            t = sd[k]
            _, st, skey, loc, numel = r["storage"]
            assert list(t.shape) == list(r["size"]) and t.stride() == r["stride"] and t.storage_offset() == r["offset"]
            shared = f", same storage as `{owner[skey]}`" if skey in owner else ""
            owner.setdefault(skey, k)
            lines.append(f"- `{k}` {str(t.dtype).removeprefix('torch.')} {list(t.shape)} `{prefix}/data/{skey}` "
                         f"({st.removeprefix('torch.')}, {loc}, numel {numel}) offset {r['offset']} stride {list(r['stride'])}"
                         f"{'' if t.is_contiguous() else ' NOT contiguous'}{shared}")
        lines.append(f"\n{len(sd)} tensors, {len(owner)} distinct storages.\n")
        if "policy.optimizer.pth" in z.namelist():
            opt = th.load(io.BytesIO(z.read("policy.optimizer.pth")), map_location="cpu", weights_only=True)
            lines.append("`policy.optimizer.pth`: an optimizer state_dict (keys " + ", ".join(f"`{k}`" for k in opt)
                         + f"; {len(opt.get('state', {}))} parameter states); not needed for inference.\n")
        if "pytorch_variables.pth" in z.namelist():
            pv = th.load(io.BytesIO(z.read("pytorch_variables.pth")), map_location="cpu", weights_only=True)
            lines.append(f"`pytorch_variables.pth`: `{pv!r}`.\n")
        lines.append(f"`_stable_baselines3_version`: `{z.read('_stable_baselines3_version').decode()}`\n")
        lines.append("`system_info.txt`:\n\n```\n" + z.read("system_info.txt").decode().strip() + "\n```\n")
    return "\n".join(lines)


LAYOUT_HEAD = """# Layout of the SB3 zips in this folder

Generated by `scripts/sb3_fixtures.py` from the zips themselves (stable-baselines3 {sb3}, torch {torch},
gymnasium {gym}); everything below each `## NAME.zip` is read from that file.

What holds for all of them:

- The outer zip (all entries stored, uncompressed) has `data`, `pytorch_variables.pth`, `policy.pth`,
  `policy.optimizer.pth`, `_stable_baselines3_version` and `system_info.txt`. Only `data` and `policy.pth`
  matter for inference.
- `data` is JSON (`json.dumps(indent=4)`). A JSON-serialisable attribute is stored as it is (e.g. a plain
  `policy_kwargs` such as `{{}}` or `{{"share_features_extractor": false, "net_arch": [32, 32]}}`). Any
  other becomes `{{":type:": str(type(x)), ":serialized:": base64(cloudpickle(x)), ...}}` followed by the
  object's first-level attributes (or a dict's items), each as it is when JSON-serialisable, else as
  `str(value)`. So in a non-plain `policy_kwargs` a class reads `"activation_fn": "<class
  'torch.nn.modules.activation.ReLU'>"`, `"features_extractor_class": "<class '__main__.MinigridCNN'>"`,
  `"optimizer_class": "<class 'torch.optim.rmsprop.RMSprop'>"`, while `net_arch`, `normalize_images`,
  `log_std_init`, `features_extractor_kwargs` stay JSON. A key SB3 was not given is absent (its default
  applies: ActorCriticPolicy net_arch pi=vf=[64, 64] and Tanh with the flatten extractor, no hidden layers
  (`[]`) after NatureCNN, NatureCNN features_dim 512; DQN [64, 64] and ReLU with the flatten extractor, `[]`
  after NatureCNN; normalize_images true; share_features_extractor true).
- A Box space: `dtype` (`"float32"`, `"uint8"`), `_shape` (a JSON list), `low`/`high`/`bounded_below`/
  `bounded_above` as numpy's `str()` of the array (line-wrapped with `\\n`, and summarised with `...` past
  1000 elements, so not always complete), `low_repr`/`high_repr` `null` here (gymnasium fills them only when
  the space was `repr()`'d before saving, then e.g. `"0.0"`), `_np_random` `null` or `"Generator(PCG64)"`.
  The exact arrays are only in `:serialized:` (a numpy `_frombuffer` call inside the pickle).
- A Discrete space: `n` and `start` are strings (`"7"`, `"0"`: numpy int64 scalars go through `str()`),
  `dtype` `"int64"`, `_shape` `[]`.
- Image observation spaces (uint8, channel-last in the env) are stored as SB3 saw them after
  `VecTransposeImage`: channel-first, `_shape` `[3, 7, 7]` / `[3, 56, 56]`, although `predict` is handed
  the env's `(7, 7, 3)` / `(56, 56, 3)` arrays and transposes them itself (then /255 when normalize_images).
- `policy_class` is `{{":type:": "<class 'abc.ABCMeta'>", "__module__": ..., "__doc__": ..., ...}}`: the
  class name appears only inside the method strings (`"__init__": "<function ActorCriticPolicy.__init__ at
  0x...>"`) and as the single global of its `:serialized:` pickle (MlpPolicy is `ActorCriticPolicy`,
  CnnPolicy `ActorCriticCnnPolicy`; DQN's `DQNPolicy` and `stable_baselines3.dqn.policies.CnnPolicy`).
- `policy.pth` is a torch.save zip (entries stored, prefix `archive/`, each storage's bytes 64-aligned,
  `byteorder` `little`): `archive/data.pkl` is a protocol-2 pickle of an OrderedDict key -> tensor, each
  tensor `torch._utils._rebuild_tensor_v2(<persistent id ('storage', torch.FloatStorage, '<k>', 'cpu',
  numel)>, offset, size, stride, requires_grad, OrderedDict())` (globals and repeated strings come back
  through the memo, BINPUT/BINGET), the raw little-endian float32 values in
  `archive/data/<k>`. (Bigger models also bring `BININT`, `LONG_BINGET`, `TUPLE3`.) All tensors here are
  contiguous with offset 0; several keys may share one storage
  (with a shared extractor, `pi_features_extractor.*` and `vf_features_extractor.*` repeat
  `features_extractor.*`).

The `:serialized:` strings are left out below; the globals their pickles reference are listed instead.

"""


def write_layout(names):
    parts = [LAYOUT_HEAD.format(sb3=sb3.__version__, torch=th.__version__, gym=gym.__version__)]
    for n in names:
        parts.append(layout_of(os.path.join(OUT, n + ".zip")))
    with open(os.path.join(OUT, "LAYOUT.md"), "w") as f:
        f.write("\n".join(parts).rstrip() + "\n")


def main():
    os.makedirs(OUT, exist_ok=True)
    only = os.environ.get("SB3_FIXTURES_ONLY")
    for fx in FIXTURES:
        if only and fx.__name__ not in only.split(","):
            continue
        fx()
    write_layout([fx.__name__ for fx in FIXTURES if os.path.exists(os.path.join(OUT, fx.__name__ + ".zip"))])


if __name__ == "__main__":
    main()
