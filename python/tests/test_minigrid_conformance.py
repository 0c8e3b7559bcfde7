"""Our MiniGrid against the `minigrid` package (3.2.0), side by side: the same seeds and actions,
and every step's observation, direction, reward and flags compared."""

import numpy as np
import pytest

import aim_iil

minigrid = pytest.importorskip("minigrid", reason="pip install minigrid==3.2.0 (the test extra)")
import gymnasium as gym  # noqa: E402


def upstream(env_id):
    if env_id == "MiniGrid-MultiRoom-N6-S6-v0":
        # Not registered upstream: the configuration the AIM authors trained on.
        from minigrid.envs import MultiRoomEnv

        return MultiRoomEnv(minNumRooms=6, maxNumRooms=6, maxRoomSize=6)
    return gym.make(env_id).unwrapped


IDS = ["MiniGrid-MultiRoom-N2-S4-v0", "MiniGrid-MultiRoom-N4-S5-v0", "MiniGrid-MultiRoom-N6-v0", "MiniGrid-MultiRoom-N6-S6-v0", "MiniGrid-FourRooms-v0"]


@pytest.mark.parametrize("env_id", IDS)
def test_same_seeds_and_actions_give_the_same_steps(env_id):
    ref = upstream(env_id)
    ours = aim_iil.make(env_id)
    rng = np.random.default_rng(7)
    for seed in range(8):
        a, _ = ref.reset(seed=seed)
        b, _ = ours.reset(seed=seed)
        assert np.array_equal(a["image"], b["image"]), f"{env_id} seed {seed}: reset image"
        assert a["direction"] == b["direction"]
        for t in range(400):
            # Mostly forward, so the agent gets somewhere (doors, the goal).
            act = int(rng.choice(7, p=[0.15, 0.15, 0.5, 0.04, 0.04, 0.08, 0.04]))
            ra = ref.step(act)
            rb = ours.step(act)
            where = f"{env_id} seed {seed} step {t} action {act}"
            assert np.array_equal(ra[0]["image"], rb[0]["image"]), where
            assert ra[0]["direction"] == rb[0]["direction"], where
            assert ra[1] == pytest.approx(rb[1], abs=1e-9), where
            assert (ra[2], ra[3]) == (rb[2], rb[3]), where
            if ra[2] or ra[3]:
                break
