#!/usr/bin/env python3
"""Record episodes of the REAL MetaDrive (`SafeMetaDriveEnv`, metadrive-simulator 0.4.3) for the
native port's conformance tests. Run by hand (not in CI), with the venv's python:

    /work/venv-md/bin/python scripts/record-metadrive.py --seeds 100-104,1050-1054 \
        --out /tmp/out_of_route_traj.jsonl.gz

The environment is the AIM authors' expert-training one: `SafeMetaDriveEnv` with
`out_of_route_done=True`, traffic density 0.06, accident probability 0.8 (SafeMetaDriveEnv's),
horizon 1500, crashes not ending an episode. Each seed is reset with `reset(seed=S)` in an env
whose `start_seed`/`num_scenarios` is the seed's block of 50 (100-149, 1050-1099, 5000-5049:
`start = S - (S - base) % 50` with base 100, 1000 or 5000 by range; a seed's scenario does not
depend on the block).

The driver: MetaDrive's own PPO expert (`metadrive/examples/ppo_expert/numpy_expert.py`, shipped
in the package; deterministic mean) with noise, so that the car leaves its route and touches
things: Gaussian noise N(0, --noise) on both action entries each step, plus "gusts": with
probability --gust-prob per step a steering offset U(-g, g) (g = --gust) held for 5 to 15 steps.
The noise is drawn from `numpy.random.default_rng(seed)` (or `--rng`). Actions are clipped to
[-1, 1] before `env.step`, as the native env does.

Output: one JSON line per episode, the format of `fixtures/metadrive/ppo_expert_traj_*.jsonl`
(`seed`, `reset_obs`, `ego`, `steps` with `t`, `action`, `ego` {position, heading, speed_kmh,
velocity}, `reward`, `cost`, `terminated`, `truncated`, `crash_vehicle`, `crash_object`,
`out_of_road`, `arrive_dest`, `route_completion`, `obs` [259]; the ego also with `frame`, the
world x and y of the chassis' right and forward axes, and `tilt`, its pitch and roll in degrees:
`convert_to_local_coordinates` projects through the tilted chassis), plus per step `crash_sidewalk`,
`out_of_route` (`vehicle.out_of_route`), `on_lane`, `on_continuous_line` (white or yellow),
`step_reward` (the driving reward before replacement), `dist_lr` (the vehicle's distance to the
route's left and right edges, `dist_to_left_side`/`dist_to_right_side`); per episode `config`
(what differs from SafeMetaDriveEnv's defaults) and `scenario`: the accident objects and traffic
after reset (class, position, heading, lane; vehicles also length, width, height), and the ego's
spawn lane. Floats are rounded to 7 significant digits (observations to 6 decimals). Gzip if
--out ends in .gz.

Assets: as scripts/real-metadrive-eval.py, creates `assets/version.txt` and an empty grass
texture inside the installed package when missing, so that nothing is downloaded.
"""

import argparse
import gzip
import importlib.util
import json
import logging
import os
import sys
import time

METADRIVE_VERSION = "0.4.3"


def ensure_assets():
    spec = importlib.util.find_spec("metadrive")
    if spec is None or not spec.origin:
        sys.exit("metadrive is not installed: pip install metadrive-simulator==0.4.3")
    assets = os.path.join(os.path.dirname(spec.origin), "assets")
    version = os.path.join(assets, "version.txt")
    current = open(version).read().strip() if os.path.exists(version) else None
    if current != METADRIVE_VERSION:
        os.makedirs(assets, exist_ok=True)
        with open(version, "w") as f:
            f.write(METADRIVE_VERSION + "\n")
    grass = os.path.join(assets, "textures", "grass1", "GroundGrassGreen002_COL_1K.jpg")
    if not os.path.exists(grass):
        os.makedirs(os.path.dirname(grass), exist_ok=True)
        open(grass, "wb").close()


def parse_seeds(text):
    out = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def block_of(seed):
    base = 100 if seed < 1000 else (1000 if seed < 5000 else 5000)
    start = seed - (seed - base) % 50
    return start, 50


def config_for(start, count, density, horizon):
    return dict(
        start_seed=start,
        num_scenarios=count,
        traffic_density=density,
        accident_prob=0.8,
        horizon=horizon,
        out_of_route_done=True,
        crash_vehicle_done=False,
        crash_object_done=False,
        use_render=False,
        image_observation=False,
        log_level=logging.ERROR,
    )


def r7(x):
    return float(f"{float(x):.7g}")


def ego_state(v):
    q = v.origin.getQuat(v.engine.origin)
    right, forward = q.getRight(), q.getForward()
    hpr = v.origin.getHpr(v.engine.origin)
    return dict(position=[r7(v.position[0]), r7(v.position[1])], heading=r7(v.heading_theta),
                speed_kmh=r7(v.speed_km_h), velocity=[r7(v.velocity[0]), r7(v.velocity[1])],
                frame=[r7(right[0]), r7(right[1]), r7(forward[0]), r7(forward[1])],
                tilt=[r7(hpr[1]), r7(hpr[2])])


def obs_list(o):
    return [round(float(x), 6) for x in o]


def scenario_dump(env):
    eng = env.engine
    objs = []
    om = getattr(eng, "object_manager", None)
    if om is not None:
        for o in om.spawned_objects.values():
            objs.append(dict(cls=type(o).__name__, position=[r7(o.position[0]), r7(o.position[1])],
                             heading=r7(o.heading_theta), lane=[str(x) for x in o.lane_index] if getattr(o, "lane_index", None) else None))
    traffic = []
    for o in eng.get_objects().values():
        if o is env.agent or not hasattr(o, "LENGTH") or type(o).__name__ in ("TrafficCone", "TrafficWarning", "TrafficBarrier"):
            continue
        traffic.append(dict(cls=type(o).__name__, name=o.name, position=[r7(o.position[0]), r7(o.position[1])],
                            heading=r7(o.heading_theta), length=r7(o.LENGTH), width=r7(o.WIDTH),
                            height=r7(getattr(o, "HEIGHT", 0.0)),
                            lane=[str(x) for x in o.lane_index] if getattr(o, "lane_index", None) else None))
    a = env.agent
    return dict(objects=objs, vehicles=traffic, ego=dict(spawn_lane=[str(x) for x in a.lane_index],
                                                          max_engine_force=r7(a.config["max_engine_force"]),
                                                          max_brake_force=r7(a.config["max_brake_force"])))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", required=True, help="e.g. 100-104,1050-1054")
    ap.add_argument("--out", required=True)
    ap.add_argument("--noise", type=float, default=0.15, help="std of the Gaussian action noise")
    ap.add_argument("--gust", type=float, default=0.6, help="max steering offset of a gust")
    ap.add_argument("--gust-prob", type=float, default=0.02, help="probability per step that a gust starts")
    ap.add_argument("--density", type=float, default=0.06)
    ap.add_argument("--horizon", type=int, default=1500)
    ap.add_argument("--max-steps", type=int, default=1500, help="steps recorded per episode at most")
    ap.add_argument("--rng", type=int, default=None, help="seed of the noise generator instead of the scenario seed (one seed only)")
    args = ap.parse_args()

    ensure_assets()
    import numpy as np
    from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv
    from metadrive.examples.ppo_expert.numpy_expert import expert
    from metadrive.version import VERSION
    if VERSION != METADRIVE_VERSION:
        sys.exit(f"metadrive-simulator {VERSION} is installed; this records 0.4.3")

    seeds = parse_seeds(args.seeds)
    if args.rng is not None and len(seeds) != 1:
        sys.exit("--rng takes one seed")
    opener = gzip.open if args.out.endswith(".gz") else open
    env, env_block = None, None
    t0 = time.time()
    with opener(args.out, "wt") as out:
        for ep, seed in enumerate(seeds):
            block = block_of(seed)
            if block != env_block:
                if env is not None:
                    env.close()
                cfg = config_for(block[0], block[1], args.density, args.horizon)
                env = SafeMetaDriveEnv(cfg)
                env_block = block
            obs, _ = env.reset(seed=seed)
            assert obs.shape == (259,), obs.shape
            rng_seed = seed if args.rng is None else args.rng
            rng = np.random.default_rng(rng_seed)
            rec = dict(seed=seed, config={k: v for k, v in cfg.items() if k != "log_level"},
                       driver=dict(noise=args.noise, gust=args.gust, gust_prob=args.gust_prob, rng_seed=rng_seed),
                       reset_obs=obs_list(obs), ego=ego_state(env.agent), scenario=scenario_dump(env), steps=[])
            gust_left, gust = 0, 0.0
            for t in range(args.max_steps):
                v = env.agent
                a = np.asarray(expert(v, deterministic=True), dtype=np.float64)
                if gust_left == 0 and rng.random() < args.gust_prob:
                    gust_left, gust = int(rng.integers(5, 16)), float(rng.uniform(-args.gust, args.gust))
                noise = rng.normal(0.0, args.noise, size=2)
                a = a + noise
                if gust_left > 0:
                    a[0] += gust
                    gust_left -= 1
                a = np.where(np.isnan(a), 0.0, np.clip(a, -1.0, 1.0))
                obs, r, terminated, truncated, info = env.step(a)
                v = env.agent
                rec["steps"].append(dict(
                    t=t, action=[float(a[0]), float(a[1])], ego=ego_state(v), reward=float(r),
                    step_reward=r7(info.get("step_reward", 0.0)), cost=float(info["cost"]),
                    terminated=bool(terminated), truncated=bool(truncated),
                    crash_vehicle=bool(info["crash_vehicle"]), crash_object=bool(info["crash_object"]),
                    crash_sidewalk=bool(info["crash_sidewalk"]), out_of_road=bool(info["out_of_road"]),
                    arrive_dest=bool(info["arrive_dest"]), out_of_route=bool(v.out_of_route), on_lane=bool(v.on_lane),
                    on_continuous_line=bool(v.on_white_continuous_line or v.on_yellow_continuous_line),
                    dist_lr=[r7(v.dist_to_left_side), r7(v.dist_to_right_side)],
                    route_completion=float(info["route_completion"]), obs=obs_list(obs)))
                if terminated or truncated:
                    break
            last = rec["steps"][-1]
            end = "arrive_dest" if last["arrive_dest"] else "out_of_road" if last["out_of_road"] else "horizon" if last["truncated"] else "cut"
            n_obj = sum(s["crash_object"] for s in rec["steps"])
            n_veh = sum(s["crash_vehicle"] for s in rec["steps"])
            n_side = sum(s["crash_sidewalk"] for s in rec["steps"])
            print(f"seed {seed}: {len(rec['steps'])} steps, {end}; crash_object {n_obj}, crash_vehicle {n_veh}, crash_sidewalk {n_side} steps"
                  f" ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)
            out.write(json.dumps(rec, separators=(",", ":")) + "\n")
    if env is not None:
        env.close()


if __name__ == "__main__":
    main()
