"""Steps per second from Python: our vector env (Rust threads) against the `minigrid` package,
and our MetaDrive. Usage: python benchmarks/bench_envs.py [--seconds S]"""

import argparse
import time

import numpy as np

import aim_iil


def rate(step, n_per_call, seconds):
    calls, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        step()
        calls += 1
    return calls * n_per_call / (time.perf_counter() - t0)


def single(env, action):
    """One step of a Gymnasium-style env with `action()`, resetting at episode ends."""

    def step():
        o, r, te, tr, _ = env.step(action())
        if te or tr:
            env.reset()

    return step


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    for n in (1, 16, 64, 256):
        venv = aim_iil.make_vec("MiniGrid-MultiRoom-N6-S6-v0", num_envs=n)
        venv.reset(seed=0)
        acts = [rng.integers(0, 7, size=n) for _ in range(64)]
        k = [0]

        def step():
            venv.step(acts[k[0] % 64])
            k[0] += 1

        print(f"aim MiniGrid-MultiRoom-N6-S6-v0 vector N={n}: {rate(step, n, args.seconds):,.0f} steps/s")
    minigrid_action = lambda: int(rng.integers(0, 7))  # noqa: E731
    env = aim_iil.make("MiniGrid-MultiRoom-N6-S6-v0")
    env.reset(seed=0)
    print(f"aim MiniGrid-MultiRoom-N6-S6-v0 single env (gymnasium API): {rate(single(env, minigrid_action), 1, args.seconds):,.0f} steps/s")
    try:
        from minigrid.envs import MultiRoomEnv

        ref = MultiRoomEnv(minNumRooms=6, maxNumRooms=6, maxRoomSize=6)
        ref.reset(seed=0)
        print(f"minigrid package MultiRoom N6-S6 single env: {rate(single(ref, minigrid_action), 1, args.seconds):,.0f} steps/s")
    except ImportError:
        print("minigrid package not installed: pip install minigrid==3.2.0")
    for n in (1, 16):
        venv = aim_iil.make_vec("MetaDrive-Safe-v0", num_envs=n)
        venv.reset(seed=0)
        a = np.tile(np.array([0.0, 0.5], dtype=np.float32), (n, 1))
        print(f"aim MetaDrive-Safe-v0 vector N={n}: {rate(lambda: venv.step(a), n, args.seconds):,.0f} steps/s")
    env = aim_iil.make("MetaDrive-Safe-v0")
    env.reset(seed=0)
    print(f"aim MetaDrive-Safe-v0 single env (gymnasium API): {rate(single(env, lambda: np.array([0.0, 0.5], dtype=np.float32)), 1, args.seconds):,.0f} steps/s")
    try:
        # The real simulator (metadrive-simulator 0.4.3), headless, state observations; see
        # scripts/README-real-metadrive.md for installing it without downloading assets.
        from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv

        real = SafeMetaDriveEnv(dict(use_render=False, num_scenarios=50, start_seed=100, traffic_density=0.05, log_level=50))
        real.reset(seed=100)
        print(f"metadrive-simulator SafeMetaDriveEnv single env: {rate(single(real, lambda: [0.0, 0.5]), 1, args.seconds):,.0f} steps/s")
        real.close()
    except ImportError:
        print("metadrive-simulator not installed: pip install metadrive-simulator==0.4.3 (optional)")


if __name__ == "__main__":
    main()
