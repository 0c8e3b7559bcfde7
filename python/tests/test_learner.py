"""The learner from Python: AIM and every baseline driven by a Python loop, with the `minigrid`
package's env and aim's BFS expert as a callable, against the native `aim train` of the same
config; resuming; external environments; bad input."""

import json
import math

import numpy as np
import pytest
import gymnasium as gym
from gymnasium import spaces

import aim_iil

minigrid = pytest.importorskip("minigrid", reason="pip install minigrid==3.2.0 (the test extra)")

ENV = "MiniGrid-MultiRoom-N2-S4-v0"
TINY = {"eval_every": 40, "eval_episodes": 3, "batch_size": 16, "grad_steps": 2, "max_total_steps": 600}
METHODS = ["aim", "bc", "hg-dagger", "ensemble-dagger", "thrifty-dagger", "pvp", "aim-no-td", "aim-reward"]


def strip(summary):
    return {k: v for k, v in summary.items() if k != "wall_s"}


def real_env():
    """The `minigrid` package's environment with the paper's four actions."""
    return aim_iil.PaperActions(gym.make(ENV))


class Counting:
    """aim's BFS expert on the real env, counting how often it is asked."""

    def __init__(self, env):
        self.bfs = aim_iil.MiniGridBFS(env)
        self.asked = 0

    def __call__(self, obs):
        self.asked += 1
        return self.bfs(obs)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_through_python_on_the_real_minigrid_is_the_native_run(method, tmp_path):
    native = aim_iil.train(method, ENV, str(tmp_path / "native"), seed=4, budget=120, config=TINY)
    env = real_env()
    expert = Counting(env)
    learner = aim_iil.Learner(method, str(tmp_path / "py"), env_id=ENV, env=env, seed=4, budget=120, config=TINY)
    driven = learner.learn(env, expert, real_env())
    assert strip(driven) == strip(native)
    # The expert is asked exactly on the expert-involved steps (robot-gated: not on the others).
    assert expert.asked == native["expert_involved_steps"]
    if method in ("aim", "ensemble-dagger", "thrifty-dagger"):
        assert expert.asked < native["total_steps"]
    # The same files: metrics (but wall time) and the last checkpoint byte for byte.
    cut = lambda p: [line.rsplit(",", 1)[0] for line in p.read_text().splitlines()]
    assert cut(tmp_path / "py/metrics.csv") == cut(tmp_path / "native/metrics.csv")
    assert (tmp_path / "py/last.safetensors").read_bytes() == (tmp_path / "native/last.safetensors").read_bytes()
    assert 'expert = "external:python"' in (tmp_path / "py/config.toml").read_text()
    # Either run's checkpoint, loaded back, acts the same and evaluates to the run's last figures.
    if method == "aim":
        for run in ("py", "native"):
            policy = aim_iil.Policy(str(tmp_path / run), "last")
            again = aim_iil.evaluate(policy, real_env(), TINY["eval_episodes"])
            assert again["success_rate"] == native["last"]["success_rate"] and math.isclose(again["mean_return"], native["last"]["mean_return"])
        with pytest.raises(ValueError, match="`best` or `last`"):
            aim_iil.Policy(str(tmp_path / "py"), "middle")


def test_a_drawn_evaluation_through_python_is_the_native_one(tmp_path):
    # The authors' evaluation: episodes drawn at random from a pool of seeds; Python draws the
    # very seeds the native loop does, so both write the same metrics.
    cfg = dict(TINY, eval_episodes=7, eval_draw_from=4)
    native = aim_iil.train("bc", ENV, str(tmp_path / "native"), seed=2, budget=120, config=cfg)
    env = real_env()
    learner = aim_iil.Learner("bc", str(tmp_path / "py"), env_id=ENV, env=env, seed=2, budget=120, config=cfg)
    assert sum(k for _, k in learner._l.eval_plan()) == 7
    assert all(0 <= s < 4 for s, _ in learner._l.eval_plan())
    driven = learner.learn(env, aim_iil.MiniGridBFS(env), real_env())
    assert strip(driven) == strip(native)
    cut = lambda p: [line.rsplit(",", 1)[0] for line in p.read_text().splitlines()]
    assert cut(tmp_path / "py/metrics.csv") == cut(tmp_path / "native/metrics.csv")


def test_aim_through_python_on_the_real_minigrid_reaches_the_native_success(tmp_path):
    # The paper's MiniGrid hyperparameters (batch 200, 32 gradient steps), a budget of 300.
    cfg = {"eval_every": 100, "eval_episodes": 20}
    native = aim_iil.train("aim", ENV, str(tmp_path / "native"), seed=0, budget=300, config=cfg)
    env = real_env()
    learner = aim_iil.Learner("aim", str(tmp_path / "py"), env_id=ENV, env=env, seed=0, budget=300, config=cfg)
    driven = learner.learn(env, aim_iil.MiniGridBFS(env), real_env())
    assert driven["best"]["success_rate"] >= 0.8, driven
    # The real env is ours step for step, so "within noise" is exact here.
    assert strip(driven) == strip(native)


def test_a_stopped_learner_resumes_to_the_same_run(tmp_path):
    env = real_env()
    whole = aim_iil.Learner("aim", str(tmp_path / "whole"), env_id=ENV, env=env, seed=6, budget=120, config=TINY).learn(env, aim_iil.MiniGridBFS(env), real_env())
    env = real_env()
    learner = aim_iil.Learner("aim", str(tmp_path / "cut"), env_id=ENV, env=env, seed=6, budget=120, config=TINY)
    stopped = learner.learn(env, aim_iil.MiniGridBFS(env), real_env(), on_step=lambda c: c["total_steps"] < 150 or c["episodes"] == 0 or not (tmp_path / "cut/state").exists())
    assert stopped == {}
    del learner  # releases the run directory's lock
    env = real_env()
    resumed = aim_iil.Learner.resume(str(tmp_path / "cut"), env=env).learn(env, aim_iil.MiniGridBFS(env), real_env())
    assert strip(resumed) == strip(whole)


class Reach(gym.Env):
    """A 2-D point that must reach the origin: an external environment (not in the registry)."""

    observation_space = spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32)
    action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.p = self.np_random.uniform(-1.0, 1.0, size=2).astype(np.float32)
        self.t = 0
        return self.p.copy(), {}

    def step(self, action):
        self.p = np.clip(self.p + 0.2 * np.asarray(action, dtype=np.float32), -2, 2).astype(np.float32)
        self.t += 1
        done = bool(np.linalg.norm(self.p) < 0.1)
        return self.p.copy(), float(done), done, self.t >= 30, {"success": done}


def test_an_external_env_and_a_python_expert_train_and_report_the_same_metrics(tmp_path):
    env = Reach()
    expert = lambda obs: np.clip(-np.asarray(obs) / 0.2, -1, 1).astype(np.float32)
    cfg = {"eval_every": 100, "eval_episodes": 5, "batch_size": 64, "max_total_steps": 1500, "aim": {"warmup_steps": 100}}
    learner = aim_iil.Learner("aim", str(tmp_path / "reach"), env_id="reach-2d", env=env, seed=1, budget=300, config=cfg)
    s = learner.learn(env, expert)
    assert s["env"] == "reach-2d" and s["method"] == "aim"
    assert s["total_steps"] > s["expert_involved_steps"], "AIM let the agent drive"
    header = (tmp_path / "reach/metrics.csv").read_text().splitlines()[0]
    assert header.startswith("expert_involved_steps,expert_data,total_steps") and "aim.beta" in header
    assert (tmp_path / "reach/best.safetensors").exists() and json.loads((tmp_path / "reach/summary.json").read_text())["seed"] == 1
    # The run's spaces are remembered: resuming needs them again and refuses others.
    with pytest.raises(ValueError, match="not a registered environment"):
        aim_iil.Learner.resume(str(tmp_path / "reach"))


def test_bad_input_raises_clear_python_errors(tmp_path):
    env = real_env()
    learner = aim_iil.Learner("aim", str(tmp_path / "r"), env_id=ENV, env=env, config=TINY, budget=120)
    with pytest.raises(RuntimeError, match="out of order"):
        learner.propose()
    with pytest.raises(ValueError, match=r"shape \[3, 3, 3\]"):
        learner.begin_episode(np.zeros((3, 3, 3), dtype=np.uint8))
    with pytest.raises(TypeError, match="uint8"):
        learner.begin_episode(np.zeros((7, 7, 3), dtype=np.float64))
    obs, _ = env.reset(seed=learner.next_episode_seed())
    learner.begin_episode(obs)
    learner.record_evaluation(aim_iil.evaluate(learner, real_env(), 1))
    _, asks = learner.propose()
    assert asks
    with pytest.raises(RuntimeError, match="asked for help"):
        learner.act(None)
    with pytest.raises(ValueError, match="outside Discrete"):
        learner.act(7)
    with pytest.raises(TypeError, match="integer"):
        learner.act("left")
    learner.act(2)
    with pytest.raises(KeyError, match="success_rate"):
        learner.record_evaluation({"episodes": 1})
    # An expert that raises, or answers nothing, stops the loop with the reason.
    env2 = real_env()
    l2 = aim_iil.Learner("bc", str(tmp_path / "r2"), env_id=ENV, env=env2, config=TINY, budget=120)

    def broken(obs):
        raise ZeroDivisionError("the operator fell asleep")

    with pytest.raises(RuntimeError, match="the expert raised at step 0.*fell asleep"):
        l2.learn(env2, broken, real_env())
    env3 = real_env()
    l3 = aim_iil.Learner("bc", str(tmp_path / "r3"), env_id=ENV, env=env3, config=TINY, budget=120)
    with pytest.raises(ValueError, match="expert returned None"):
        l3.learn(env3, lambda obs: None, real_env())
    for i, (wrong, error, why) in enumerate([(np.array([1, 2]), ValueError, "expected one integer"), ([1, 2], TypeError, "expected an integer"), (1.5, TypeError, "expected an integer")]):
        e = real_env()
        l = aim_iil.Learner("bc", str(tmp_path / f"shape{i}"), env_id=ENV, env=e, config=TINY, budget=120)
        with pytest.raises(error, match=why):
            l.learn(e, lambda obs: wrong, real_env())
    # Unknown methods, keys and a directory in use.
    with pytest.raises(ValueError, match="unknown variant `dagger`, expected one of `aim`"):
        aim_iil.Learner("dagger", str(tmp_path / "x"), env_id=ENV, env=env)
    with pytest.raises(ValueError, match="bugdet"):
        aim_iil.Learner("aim", str(tmp_path / "y"), env_id=ENV, env=env, config={"bugdet": 3})
    with pytest.raises(RuntimeError, match="not empty"):
        aim_iil.Learner("aim", str(tmp_path / "r"), env_id=ENV, env=env)
    # The env's spaces must be the registered id's.
    with pytest.raises(ValueError, match="spaces"):
        aim_iil.Learner("aim", str(tmp_path / "z"), env_id=ENV, env=gym.make(ENV))
    with pytest.raises(ValueError, match="unsupported spaces"):
        aim_iil.Learner("aim", str(tmp_path / "w"), env_id="thing", observation_space=spaces.Discrete(3), action_space=spaces.Discrete(2))


def test_neural_experts_act_on_observations_alone():
    env = aim_iil.make("MetaDrive-Safe-v0")
    obs, _ = env.reset(seed=100)
    neural = aim_iil.Expert(env, "neural")
    a = neural(obs)
    assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    # The same answer from the observation alone as from the env's state.
    assert np.array_equal(a, neural.act(env))
    with pytest.raises(ValueError, match="full state"):
        aim_iil.Expert(env, "planner")(obs)
    with pytest.raises(ValueError, match="expected 259"):
        neural(np.zeros(5, dtype=np.float32))
