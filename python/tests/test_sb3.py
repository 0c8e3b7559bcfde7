"""stable-baselines3 zips as experts through the Python package: the committed fixtures
(crates/aim-learn/tests/fixtures/sb3, written by SB3 itself) give SB3's own actions."""
import gzip
import json
from pathlib import Path

import numpy as np
import pytest

import aim_iil

FIXTURES = Path(__file__).resolve().parents[2] / "crates/aim-learn/tests/fixtures/sb3"


def cases(name):
    with gzip.open(FIXTURES / f"{name}.json.gz", "rt") as f:
        return json.load(f)


def test_an_sb3_minigrid_policy_answers_as_sb3_predicts():
    fx = cases("ppo_mlp_discrete_minigrid")
    env = aim_iil.make("MiniGrid-MultiRoom-N4-S5-v0")
    expert = aim_iil.Expert(env, f"sb3:{FIXTURES / 'ppo_mlp_discrete_minigrid.zip'}")
    for c in fx["cases"][:100]:
        obs = np.asarray(c["obs"], dtype=np.uint8).reshape(fx["obs_shape"])
        assert expert(obs) == c["action"]


def test_an_sb3_gaussian_policy_on_metadrive_shaped_observations():
    fx = cases("ppo_mlp_box")
    env = aim_iil.make("MetaDrive-Safe-v0")
    expert = aim_iil.Expert(env, f"sb3:{FIXTURES / 'ppo_mlp_box.zip'}")
    for c in fx["cases"][:100]:
        a = expert(np.asarray(c["obs"], dtype=np.float32))
        assert np.allclose(a, c["action"], atol=1e-5)
    env.reset(seed=100)
    a = expert.act(env)
    assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    sampled = aim_iil.Expert(env, f"sb3-sampled:{FIXTURES / 'ppo_mlp_box.zip'}", seed=3)
    assert not np.array_equal(sampled.act(env), a)


def test_a_custom_extractor_or_a_wrong_space_is_refused():
    env = aim_iil.make("MiniGrid-MultiRoom-N4-S5-v0")
    with pytest.raises(ValueError, match="MinigridCNN"):
        aim_iil.Expert(env, f"sb3:{FIXTURES / 'ppo_custom_extractor.zip'}")
    with pytest.raises(ValueError, match="does not fit"):
        aim_iil.Expert(env, f"sb3:{FIXTURES / 'ppo_mlp_box.zip'}")
