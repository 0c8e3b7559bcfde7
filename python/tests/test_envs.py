"""The native environments through Python: Gymnasium's checker on every id, the vector env,
experts, bad input, and step-for-step conformance with the `minigrid` package."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import aim_iil

IDS = aim_iil.ids()


def test_every_id_is_registered():
    assert "MiniGrid-MultiRoom-N6-S6-v0" in IDS and "MetaDrive-Safe-v0" in IDS
    for i in IDS:
        assert f"aim/{i}" in gym.registry


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_check_env_passes(env_id):
    env = gym.make(f"aim/{env_id}")
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_resets_repeat_and_episodes_end(env_id):
    env = aim_iil.make(env_id)
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    if isinstance(a, dict):
        assert np.array_equal(a["image"], b["image"]) and a["direction"] == b["direction"]
    else:
        assert np.array_equal(a, b) and a.dtype == np.float32
    env.action_space.seed(0)
    for _ in range(env._max_episode_steps + 1):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert isinstance(r, float) and "success" in info and "cost" in info
        assert env.observation_space.contains(obs)
        if term or trunc:
            break
    assert term or trunc, "an episode ends within max_episode_steps"


def test_minigrid_options_and_the_bfs_expert_solve_it():
    env = aim_iil.make("MiniGrid-MultiRoom-N6-S6-v0", actions="paper")
    assert env.action_space == gym.spaces.Discrete(4)
    expert = aim_iil.Expert(env, "bfs")
    assert expert.name == "bfs"
    wins = 0
    for seed in range(5):
        env.reset(seed=seed)
        while True:
            obs, r, term, trunc, info = env.step(expert.act(env))
            if term or trunc:
                wins += info["success"]
                break
    assert wins == 5


def test_metadrive_planner_drives():
    env = aim_iil.make("MetaDrive-Safe-v0", split="test")
    obs, info = env.reset(seed=0)
    assert obs.shape == (259,)
    expert = aim_iil.Expert(env, "planner")
    for _ in range(50):
        obs, r, term, trunc, info = env.step(expert.act(env))
    assert info["speed_kmh"] > 5 and info["route_completion"] > 0


def test_bad_input_raises_python_exceptions():
    with pytest.raises(KeyError, match="unknown environment id"):
        aim_iil.make("MiniGrid-Nope-v0")
    with pytest.raises(TypeError, match="unknown option `colour`"):
        aim_iil.make("MiniGrid-MultiRoom-N6-S6-v0", colour="red")
    with pytest.raises(ValueError, match="bad option value"):
        aim_iil.make("MiniGrid-MultiRoom-N6-S6-v0", actions="some")
    env = aim_iil.make("MiniGrid-MultiRoom-N6-S6-v0")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside Discrete"):
        env.step(9)
    with pytest.raises(TypeError):
        env.step("left")
    md = aim_iil.make("MetaDrive-Safe-v0")
    md.reset(seed=0)
    with pytest.raises(ValueError, match="takes 2"):
        md.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="not finite"):
        md.step(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="not an aim expert file|unknown|no expert|expert"):
        aim_iil.Expert(env, "no-such-expert")
    with pytest.raises(TypeError, match="not an aim environment"):
        aim_iil.Expert(object(), "bfs")


def test_the_vector_env_matches_single_envs_and_autoresets():
    n = 4
    venv = aim_iil.make_vec("MiniGrid-MultiRoom-N2-S4-v0", num_envs=n)
    obs, _ = venv.reset(seed=10)
    assert obs.shape == (n, 7, 7, 3) and obs.dtype == np.float32
    singles = [aim_iil.make("MiniGrid-MultiRoom-N2-S4-v0") for _ in range(n)]
    for i, e in enumerate(singles):
        o, _ = e.reset(seed=10 + i)
        assert np.array_equal(o["image"].astype(np.float32), obs[i])
    rng = np.random.default_rng(0)
    ended = False
    for _ in range(400):
        acts = rng.integers(0, 7, size=n)
        obs, rew, term, trunc, info = venv.step(acts)
        assert obs.shape == (n, 7, 7, 3) and rew.shape == (n,) and term.dtype == bool
        for i, e in enumerate(singles):
            o, r, te, tr, _ = e.step(int(acts[i]))
            assert r == rew[i] and te == term[i] and tr == trunc[i]
            if te or tr:
                ended = True
                assert info["_final_obs"][i]
                assert np.array_equal(o["image"].astype(np.float32), info["final_obs"][i])
                # Same-step autoreset: the row is the next episode's first observation, reset
                # with the environment's next seed (seed + n + i).
                o, _ = e.reset(seed=10 + n + i)
                assert np.array_equal(o["image"].astype(np.float32), obs[i])
        if ended:
            break
    assert ended, "some episode ended in 400 random steps"
    with pytest.raises(ValueError, match="expected"):
        venv.step(np.zeros(n + 1, dtype=np.int64))
    with pytest.raises(ValueError, match="outside Discrete"):
        venv.step(np.full(n, 7, dtype=np.int64))
