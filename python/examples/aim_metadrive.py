"""AIM trained on the real MetaDrive simulator through aim's Python learner.

The environment is metadrive-simulator's own SafeMetaDriveEnv (0.4.3), the expert MetaDrive's
own PPO expert (`metadrive.examples.ppo_expert`), called only where AIM asks for help. The run
directory is `aim train`'s: `aim report OUT` draws it, and the checkpoints run in aim's native
`MetaDrive-Safe-v0` too (`aim eval`).

    pip install ./python metadrive-simulator==0.4.3
    python python/examples/aim_metadrive.py --out runs/aim-metadrive-real --budget 2000

Scenarios: training on MetaDrive's seeds 100-149 and evaluation on 1000-1049, as aim's
`MetaDrive-Safe-v0` splits them (a reset seed s maps to start + (s - start) mod 50).
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import aim_iil


class Scenarios(gym.Wrapper):
    """Maps any reset seed onto the env's scenario range, as aim's native MetaDrive does."""

    def __init__(self, env, start: int, count: int):
        super().__init__(env)
        self.start, self.count = start, count

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            seed = self.start + (seed - self.start) % self.count
        # MetaDrive 0.4.3's reset takes no `options`.
        return self.env.reset(seed=seed)


def make_simulator():
    """One SafeMetaDriveEnv for training and evaluation (MetaDrive's engine is one per process),
    allowed every seed from 100 to 1049; a scenario depends on its seed only."""
    from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv

    # horizon 1500: aim's MetaDrive-Safe-v0 (upstream 0.4.3 leaves episodes unbounded).
    return SafeMetaDriveEnv(dict(use_render=False, num_scenarios=950, start_seed=100, traffic_density=0.05, horizon=1500, log_level=50))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="the run directory (must not exist)")
    p.add_argument("--method", default="aim")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", type=int, default=2000, help="expert-involved steps")
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument("--eval-episodes", type=int, default=20, help="each on one test scenario (1000 + k)")
    p.add_argument("--config", default="{}", help='further config keys as JSON, e.g. \'{"aim": {"delta": 0.05}}\'')
    p.add_argument("--stochastic-expert", action="store_true", help="sample the PPO expert's actions")
    a = p.parse_args()

    from metadrive.examples.ppo_expert.numpy_expert import expert as ppo_expert

    sim = make_simulator()
    train_env, test_env = Scenarios(sim, 100, 50), Scenarios(sim, 1000, 50)
    asked = 0

    def expert(obs):
        nonlocal asked
        asked += 1
        act = ppo_expert(sim.agent, deterministic=not a.stochastic_expert)
        return np.clip(np.asarray(act, dtype=np.float32), -1.0, 1.0)

    cfg = {"eval_every": a.eval_every, "eval_episodes": a.eval_episodes, **json.loads(a.config)}
    learner = aim_iil.Learner(a.method, a.out, env_id="MetaDrive-Safe-v0", env=train_env, seed=a.seed, budget=a.budget, config=cfg)
    start = time.time()

    def progress(c):
        if c["total_steps"] % 500 == 0:
            print(f"{time.time() - start:7.0f}s  steps {c['total_steps']:6d}  expert-involved {c['expert_involved_steps']:5d}/{c['budget']}  asked {asked}", flush=True)

    summary = learner.learn(train_env, expert, test_env, on_step=progress)
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
