#!/usr/bin/env python3
"""Evaluate a policy trained by our native code inside the REAL MetaDrive simulator.

    scripts/real-metadrive-eval.py RUN_DIR [--checkpoint best|last] [--episodes 50] [--json]
    scripts/real-metadrive-eval.py --expert FILE.safetensors [--sample] [--seed S] [--episodes 50] [--json]

RUN_DIR is an `aim train` run directory on MetaDrive-Safe-v0 (config.toml, best.safetensors,
last.safetensors). The policy (a PolicyMlp: `l{i}.weight` [out, in], `l{i}.bias`, ReLU after the
hidden layers, tanh on the output; or an ensemble `member{m}.l{i}.*`, acting with the mean of its
members' actions, as `aim eval` does) drives `SafeMetaDriveEnv` of metadrive-simulator 0.4.3
configured as our native MetaDrive-Safe-v0 evaluation environment: the run's evaluation split
(test: maps 1000-1049), episode i on map start + ((eval_seed_start + i - start) mod 50), traffic
density 0.05 unless the run sets one, accident probability 0.8, horizon 1500, crashes do not end
an episode, out of road (off every lane, on a continuous line, on the sidewalk) does.

With a run directory the native figures of the same weights are printed beside the real ones:
`target/release/aim eval --run RUN_DIR --checkpoint C --episodes N --json` (route completion and
cost, which that command does not print, are taken from the run's metrics.csv row with the same
success, return and length, when there is one).

--expert FILE: an `aim-expert/1` safetensors file (metadata format, env, net = mlp,
action = continuous, obs_norm; tensors l{i}.*, log_std [2], obs_mean/obs_var [259] when
obs_norm): deterministic = the tanh mean; --sample draws mean + exp(log_std) * N(0, 1) (numpy,
seeded by --seed) and clips to [-1, 1].

Needs `pip install metadrive-simulator==0.4.3` (numpy comes with it); see
scripts/README-real-metadrive.md. Runs headless. MetaDrive downloads its assets at the first
engine start unless metadrive/assets/version.txt reads 0.4.3 and
metadrive/assets/textures/grass1/GroundGrassGreen002_COL_1K.jpg exists
(`AssetLoader.should_update_asset`); without rendering nothing else in the assets is read, so
this script creates those two files (the texture empty) inside the installed package when they
are missing, and never downloads anything.
"""

import argparse
import importlib.util
import json
import logging
import math
import os
import struct
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ENV_ID = "MetaDrive-Safe-v0"
METADRIVE_VERSION = "0.4.3"
OBS_DIM = 259
OBS_DIM_WITH_OTHERS = 275

# Our native MetaDrive-Safe-v0 (crates/aim-envs/src/metadrive/env.rs, DriveConfig::safe).
SPLITS = {"train": (100, 50), "test": (1000, 50)}
NATIVE_DENSITY = 0.05  # RECORDED_DENSITY: what the recorded scenarios hold (not the spec's 0.06)
ACCIDENT_PROB = 0.8
HORIZON = 1500
# [env] keys of config.toml and what this script does with them.
ENV_KEYS = {"id", "split", "eval_split", "scenarios", "scenario_seeds", "traffic_density", "with_others", "ramp_fix", "actions", "frame_stack"}


class Refused(Exception):
    """Something this script cannot evaluate faithfully; the message says why."""


# ---------------------------------------------------------------- safetensors (no dependency)

_DTYPES = {"F32": "<f4", "F64": "<f8", "F16": "<f2", "BF16": None}


def read_safetensors(path):
    """Returns ({name: float32 ndarray}, metadata dict)."""
    import numpy as np
    with open(path, "rb") as f:
        raw = f.read()
    if len(raw) < 8:
        raise Refused(f"{path}: not a safetensors file (too short)")
    (n,) = struct.unpack("<Q", raw[:8])
    if n > len(raw) - 8:
        raise Refused(f"{path}: not a safetensors file (header length {n} beyond the file)")
    try:
        header = json.loads(raw[8:8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise Refused(f"{path}: not a safetensors file ({e})")
    meta = header.pop("__metadata__", None) or {}
    data = raw[8 + n:]
    tensors = {}
    for name, t in header.items():
        dt = _DTYPES.get(t.get("dtype"))
        if dt is None:
            raise Refused(f"{path}: tensor {name} has dtype {t.get('dtype')}; only F32/F64/F16 are read")
        a, b = t["data_offsets"]
        arr = np.frombuffer(data[a:b], dtype=dt).astype(np.float32)
        shape = tuple(t["shape"])
        if arr.size != (math.prod(shape) if shape else 1):
            raise Refused(f"{path}: tensor {name}: {arr.size} values for shape {list(shape)}")
        tensors[name] = arr.reshape(shape)
    return tensors, meta


# ---------------------------------------------------------------- networks

class Mlp:
    """y = out(... act(x W0^T + b0) ...), PyTorch layout, layer count read from the tensors; `act`
    relu or tanh, `out` tanh or linear (an expert file's meta.activation / meta.mean_output)."""

    def __init__(self, tensors, prefix, path, activation="relu", output="tanh"):
        if activation not in ("relu", "tanh") or output not in ("tanh", "linear"):
            raise Refused(f"{path}: activation {activation!r} / mean output {output!r}: expected relu|tanh / tanh|linear")
        self.activation, self.output = activation, output
        self.layers = []
        i = 0
        while f"{prefix}l{i}.weight" in tensors:
            w, bname = tensors[f"{prefix}l{i}.weight"], f"{prefix}l{i}.bias"
            if bname not in tensors:
                raise Refused(f"{path}: {prefix}l{i}.weight without {bname}")
            b = tensors[bname]
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise Refused(f"{path}: {prefix}l{i}: weight {list(w.shape)} and bias {list(b.shape)} are not a dense layer [out, in], [out]")
            if self.layers and self.layers[-1][0].shape[0] != w.shape[1]:
                raise Refused(f"{path}: {prefix}l{i}.weight takes {w.shape[1]} inputs, the layer before gives {self.layers[-1][0].shape[0]}")
            self.layers.append((w, b))
            i += 1
        if not self.layers:
            raise Refused(f"{path}: no {prefix}l0.weight: not an MLP policy")
        self.names = {f"{prefix}l{j}.{k}" for j in range(i) for k in ("weight", "bias")}
        self.n_in, self.n_out = self.layers[0][0].shape[1], self.layers[-1][0].shape[0]

    def __call__(self, x):
        import numpy as np
        h = x
        for j, (w, b) in enumerate(self.layers):
            h = h @ w.T + b
            if j + 1 < len(self.layers):
                h = np.maximum(h, 0.0) if self.activation == "relu" else np.tanh(h)
            elif self.output == "tanh":
                h = np.tanh(h)
        return h

    def describe(self):
        return " -> ".join([str(self.n_in)] + [str(w.shape[0]) for w, _ in self.layers])


class Actor:
    """What acts: one MLP, or the mean of an ensemble's members; optional normalisation/sampling."""

    def __init__(self, nets, kind, path, obs_mean=None, obs_var=None, log_std=None, sample=False, seed=0):
        import numpy as np
        self.nets, self.kind, self.path = nets, kind, path
        self.obs_mean, self.obs_var, self.log_std, self.sample = obs_mean, obs_var, log_std, sample
        self.rng = np.random.default_rng(seed)
        n_in = {n.n_in for n in nets}
        n_out = {n.n_out for n in nets}
        if len(n_in) != 1 or len(n_out) != 1:
            raise Refused(f"{path}: ensemble members of different shapes")
        self.n_in, self.n_out = n_in.pop(), n_out.pop()
        if self.n_out != 2:
            raise Refused(f"{path}: the network has {self.n_out} outputs; a MetaDrive policy has 2 (steering, throttle)")

    def act(self, obs):
        import numpy as np
        x = np.asarray(obs, dtype=np.float32)
        if self.obs_mean is not None:
            x = np.clip((x - self.obs_mean) / np.sqrt(self.obs_var + np.float32(1e-8)), -10.0, 10.0).astype(np.float32)
        a = np.mean([n(x) for n in self.nets], axis=0) if len(self.nets) > 1 else self.nets[0](x)
        if self.sample:
            a = a + np.exp(self.log_std) * self.rng.standard_normal(a.shape).astype(np.float32)
        # A linear mean is clipped as the native expert clips it (a tanh one is inside already).
        return np.clip(a, -1.0, 1.0)

    def describe(self):
        s = self.nets[0].describe()
        if len(self.nets) > 1:
            s = f"ensemble of {len(self.nets)} x ({s}), mean action"
        if self.obs_mean is not None:
            s += ", normalised input"
        if self.log_std is not None:
            s += ", sampled" if self.sample else ", deterministic (mean)"
        return s


def load_policy_checkpoint(path):
    tensors, _ = read_safetensors(path)
    members = sorted({k.split(".", 1)[0] for k in tensors if k.startswith("member")})
    if members:
        idx = []
        for m in members:
            try:
                idx.append(int(m[len("member"):]))
            except ValueError:
                raise Refused(f"{path}: tensor prefix `{m}` is not member<N>")
        if sorted(idx) != list(range(len(idx))):
            raise Refused(f"{path}: ensemble members {sorted(idx)} are not 0..{len(idx) - 1}")
        nets = [Mlp(tensors, f"member{m}.", path) for m in range(len(idx))]
    else:
        nets = [Mlp(tensors, "", path)]
    used = set().union(*(n.names for n in nets))
    extra = sorted(set(tensors) - used)
    if extra:
        raise Refused(f"{path}: tensors this script does not know ({', '.join(extra[:8])}{' ...' if len(extra) > 8 else ''}): "
                      "only an MLP policy (l<i>.weight/bias) or an ensemble of them (member<m>.l<i>.*) is supported")
    return Actor(nets, "ensemble" if members else "policy", path)


def load_expert(path, sample, seed):
    tensors, meta = read_safetensors(path)
    want = {"format": "aim-expert/1"}
    if meta.get("format") != want["format"]:
        raise Refused(f"{path}: metadata format is {meta.get('format')!r}, expected 'aim-expert/1'")
    if meta.get("env") != ENV_ID:
        raise Refused(f"{path}: an expert for {meta.get('env')!r}; this script evaluates {ENV_ID} only")
    if meta.get("net") != "mlp":
        raise Refused(f"{path}: net {meta.get('net')!r}: only 'mlp' experts are supported here")
    if meta.get("action") != "continuous":
        raise Refused(f"{path}: action {meta.get('action')!r}: only 'continuous' experts are supported here")
    if meta.get("obs_norm") not in ("true", "false"):
        raise Refused(f"{path}: obs_norm {meta.get('obs_norm')!r}, expected 'true' or 'false'")
    norm = meta["obs_norm"] == "true"
    info = json.loads(meta.get("meta", "{}"))
    net = Mlp(tensors, "", path, activation=info.get("activation", "relu"), output=info.get("mean_output", "tanh"))
    if "log_std" not in tensors or tensors["log_std"].shape != (2,):
        raise Refused(f"{path}: needs a log_std tensor of shape [2]")
    names = set(net.names) | {"log_std"}
    mean = var = None
    if norm:
        for k in ("obs_mean", "obs_var"):
            if k not in tensors or tensors[k].shape != (net.n_in,):
                raise Refused(f"{path}: obs_norm is true but {k} is missing or not of shape [{net.n_in}]")
        mean, var = tensors["obs_mean"], tensors["obs_var"]
        if (var < 0).any():
            raise Refused(f"{path}: obs_var has negative entries")
        names |= {"obs_mean", "obs_var"}
    extra = sorted(set(tensors) - names)
    if extra:
        raise Refused(f"{path}: unexpected tensors {extra[:8]}")
    return Actor([net], "expert", path, obs_mean=mean, obs_var=var, log_std=tensors["log_std"], sample=sample, seed=seed)


# ---------------------------------------------------------------- the run's configuration

def load_toml(path):
    try:
        import tomllib
    except ModuleNotFoundError:  # Python < 3.11
        try:
            import tomli as tomllib
        except ModuleNotFoundError:
            raise Refused("reading config.toml needs Python 3.11 (tomllib) or `pip install tomli`")
    with open(path, "rb") as f:
        return tomllib.load(f)


def env_setup_from_run(cfg, run_dir):
    """The real-simulator settings matching the run's native evaluation environment."""
    env = cfg.get("env", {})
    if env.get("id") != ENV_ID:
        raise Refused(f"{run_dir}: env.id is {env.get('id')!r}; this script evaluates {ENV_ID} runs only")
    unknown = sorted(set(env) - ENV_KEYS)
    if unknown:
        raise Refused(f"{run_dir}: [env] option(s) {unknown} are not known to this script, so it cannot say the real simulator matches")
    if env.get("ramp_fix"):
        raise Refused(f"{run_dir}: env.ramp_fix = true builds different maps; upstream MetaDrive has no such option")
    if env.get("frame_stack", 1) != 1:
        raise Refused(f"{run_dir}: env.frame_stack is a MiniGrid option")
    notes = []
    split = env.get("eval_split", "test")
    if split not in SPLITS:
        raise Refused(f"{run_dir}: env.eval_split {split!r}: expected train or test")
    start, count = SPLITS[split]
    if env.get("scenario_seeds") is not None:
        first, last = env["scenario_seeds"]
        if last < first:
            raise Refused(f"{run_dir}: env.scenario_seeds {first}-{last}")
        start, count = int(first), int(last) - int(first) + 1
        notes.append(f"scenario_seeds {first}-{last} (train and evaluation)")
    if env.get("scenarios"):
        notes.append(f"env.scenarios = {env['scenarios']!r}: the native env read recorded scenarios; the real simulator builds its own for the same seeds (the recordings came from it)")
    density = float(env.get("traffic_density", NATIVE_DENSITY))
    return dict(split=split, start=start, count=count, density=density, with_others=bool(env.get("with_others", False)),
                eval_seed_start=int(cfg.get("eval_seed_start", 0)), notes=notes)


# ---------------------------------------------------------------- the real simulator

def ensure_assets():
    """Creates the two files that stop MetaDrive from downloading its assets (see the docstring)."""
    spec = importlib.util.find_spec("metadrive")
    if spec is None or not spec.origin:
        raise Refused("metadrive is not installed: pip install metadrive-simulator==0.4.3 (see scripts/README-real-metadrive.md)")
    pkg = os.path.dirname(spec.origin)
    assets = os.path.join(pkg, "assets")
    made = []
    version = os.path.join(assets, "version.txt")
    current = open(version).read().strip() if os.path.exists(version) else None
    if current != METADRIVE_VERSION:
        os.makedirs(assets, exist_ok=True)
        with open(version, "w") as f:
            f.write(METADRIVE_VERSION + "\n")
        made.append(version)
    grass = os.path.join(assets, "textures", "grass1", "GroundGrassGreen002_COL_1K.jpg")
    if not os.path.exists(grass):
        os.makedirs(os.path.dirname(grass), exist_ok=True)
        open(grass, "wb").close()
        made.append(grass)
    return made


def make_real_env(setup):
    import metadrive
    from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv
    from metadrive.version import VERSION
    if VERSION != METADRIVE_VERSION:
        raise Refused(f"metadrive-simulator {VERSION} is installed; this script reproduces 0.4.3 (pip install metadrive-simulator==0.4.3)")
    config = dict(
        start_seed=setup["start"],
        num_scenarios=setup["count"],
        map=3,  # 3 blocks after the first, lanes 3 x 3.5 m (defaults)
        traffic_density=setup["density"],
        accident_prob=ACCIDENT_PROB,
        horizon=HORIZON,
        truncate_as_terminate=False,
        crash_vehicle_done=False,
        crash_object_done=False,
        out_of_road_done=True,
        out_of_route_done=False,      # the authors' HumanInTheLoopEnv sets True; our native env (and SafeMetaDriveEnv) do not
        on_continuous_line_done=True,
        on_broken_line_done=False,
        random_spawn_lane_index=True,
        random_traffic=False,
        use_render=False,
        image_observation=False,
        log_level=logging.WARNING,
    )
    if setup["with_others"]:
        config["vehicle_config"] = dict(lidar=dict(num_others=4))
    env = SafeMetaDriveEnv(config)
    want = (OBS_DIM_WITH_OTHERS,) if setup["with_others"] else (OBS_DIM,)
    if tuple(env.observation_space.shape) != want:
        env.close()
        raise Refused(f"the real observation space is {env.observation_space.shape}, expected {want}")
    return env, config, metadrive.__file__


def load_fixtures():
    """Recorded scenarios (fixtures/metadrive/safe_maps_*.json) by seed, where present."""
    out = {}
    for name in ("safe_maps_seed100-149.json", "safe_maps_seed1000-1049.json"):
        p = os.path.join(REPO, "fixtures", "metadrive", name)
        if os.path.exists(p):
            with open(p) as f:
                out.update({int(k): v for k, v in json.load(f).items()})
    return out


def scenario_mismatch(env, rec):
    """Compares the real scenario after reset with the recording our native env reproduces: the
    ego's spawn lane and engine force, the accident objects and the parked traffic. None if equal."""
    agent = env.agent
    why = []
    if list(agent.lane_index) != list(rec["ego"]["spawn_lane"]):
        why.append(f"spawn lane {agent.lane_index} vs {rec['ego']['spawn_lane']}")
    if abs(float(agent.config["max_engine_force"]) - rec["ego"]["max_engine_force"]) > 1e-2:
        why.append(f"engine force {agent.config['max_engine_force']:.2f} vs {rec['ego']['max_engine_force']:.2f}")

    def key(cls, pos):
        return (cls, round(float(pos[0]), 0), round(float(pos[1]), 0))

    om = getattr(env.engine, "object_manager", None)
    real_objs = sorted(key(type(o).__name__, o.position) for o in (om.spawned_objects.values() if om else []))
    rec_objs = sorted(key(o["cls"], o["position"]) for o in rec["objects"])
    if real_objs != rec_objs:
        why.append(f"objects {len(real_objs)} vs {len(rec_objs)} recorded (or at other places)")
    tm = env.engine.traffic_manager
    real_tr = []
    for group in tm.block_triggered_vehicles:
        for v in tm.get_objects(group.vehicles).values():
            real_tr.append(key(type(v).__name__, v.position))
    rec_tr = sorted(key(v["cls"], v["position"]) for g in rec["traffic"] for v in g["vehicles"])
    if sorted(real_tr) != rec_tr:
        why.append(f"traffic {len(real_tr)} vs {len(rec_tr)} recorded (or other classes/places)")
    return "; ".join(why) or None


def run_real(actor, setup, episodes, progress):
    import numpy as np
    made = ensure_assets()
    t0 = time.time()
    env, config, md_path = make_real_env(setup)
    fixtures = load_fixtures()
    if actor.n_in != env.observation_space.shape[0]:
        env.close()
        raise Refused(f"{actor.path}: the network takes {actor.n_in} inputs, the observation has {env.observation_space.shape[0]}")
    rows, mismatches, checked, steps_total, t_steps = [], [], 0, 0, 0.0
    try:
        for i in range(episodes):
            seed = setup["eval_seed_start"] + i
            scen = setup["start"] + (seed - setup["start"]) % setup["count"]
            obs, _ = env.reset(seed=scen)
            if scen in fixtures and not setup["with_others"]:
                checked += 1
                m = scenario_mismatch(env, fixtures[scen])
                if m:
                    mismatches.append({"map": scen, "why": m})
            ret = cost = 0.0
            length = 0
            flags = dict(crash_vehicle=False, crash_object=False, out_of_road=False, arrive_dest=False, crash_building=False, crash_sidewalk=False)
            ts = time.time()
            while True:
                a = np.asarray(actor.act(obs), dtype=np.float64)
                a = np.where(np.isnan(a), 0.0, np.clip(a, -1.0, 1.0))  # as the native env: clip, NaN -> 0
                obs, r, terminated, truncated, info = env.step(a)
                ret += float(r)
                cost += float(info.get("cost", 0.0))
                length += 1
                for k in flags:
                    flags[k] = flags[k] or bool(info.get(k, False))
                if terminated or truncated:
                    break
            t_steps += time.time() - ts
            steps_total += length
            if info.get("arrive_dest"):
                end = "arrive_dest"
            elif info.get("out_of_road"):
                end = "out_of_road"
            elif info.get("crash_building"):
                end = "crash_building"
            elif truncated or info.get("max_step"):
                end = "horizon"
            else:
                end = "other"
            row = dict(episode=i, seed=seed, map=scen, success=bool(flags["arrive_dest"]),
                       route_completion=float(info.get("route_completion", float("nan"))),
                       crash=flags["crash_vehicle"] or flags["crash_object"], crash_vehicle=flags["crash_vehicle"],
                       crash_object=flags["crash_object"], out_of_road=flags["out_of_road"], cost=cost,
                       length=length, end=end)
            row["return"] = ret
            if flags["crash_building"] or flags["crash_sidewalk"]:
                row["crash_building"], row["crash_sidewalk"] = flags["crash_building"], flags["crash_sidewalk"]
            rows.append(row)
            if progress:
                print(f"  ep {i:3d} map {scen}: {end:12s} len {length:5d}  rc {row['route_completion']:.3f}  cost {cost:6.1f}  return {ret:8.2f}", file=sys.stderr, flush=True)
    finally:
        env.close()
    n = max(len(rows), 1)
    mean = lambda k: sum(float(r[k]) for r in rows) / n
    summary = dict(episodes=len(rows), success_rate=mean("success"), route_completion=mean("route_completion"),
                   crash_rate=mean("crash"), crash_vehicle_rate=mean("crash_vehicle"), crash_object_rate=mean("crash_object"),
                   out_of_road_rate=mean("out_of_road"), mean_cost=mean("cost"), mean_return=mean("return"), mean_length=mean("length"))
    config_out = {k: v for k, v in config.items() if k != "log_level"}
    meta = dict(metadrive=METADRIVE_VERSION, metadrive_path=os.path.dirname(md_path), assets_created=made, config=config_out,
                scenario_check=dict(checked=checked, mismatched=mismatches),
                wall_s=time.time() - t0, steps=steps_total, steps_per_s=steps_total / t_steps if t_steps > 0 else None)
    return summary, rows, meta


# ---------------------------------------------------------------- native figures

def native_eval(aim, run_dir, checkpoint, episodes, seed):
    cmd = [aim, "eval", "--run", run_dir, "--checkpoint", checkpoint, "--episodes", str(episodes), "--json"]
    if seed is not None:
        cmd += ["--seed", str(seed)]
    t0 = time.time()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as e:
        return None, f"cannot run {aim}: {e}", cmd
    if p.returncode != 0:
        return None, f"`{' '.join(cmd)}` failed ({p.returncode}): {p.stderr.strip()[-500:]}", cmd
    try:
        line = [ln for ln in p.stdout.splitlines() if ln.strip().startswith("{")][-1]
        out = json.loads(line)
    except (IndexError, json.JSONDecodeError):
        return None, f"`{' '.join(cmd)}` printed no JSON: {p.stdout[-300:]}", cmd
    out["wall_s"] = time.time() - t0
    # route completion and cost from the run's own evaluation of these weights, when it is there.
    if ("route_completion" not in out or "mean_cost" not in out) and seed is None:
        csv = os.path.join(run_dir, "metrics.csv")
        if os.path.exists(csv):
            import csv as csvmod
            with open(csv) as f:
                for r in csvmod.DictReader(f):
                    try:
                        same = all(abs(float(r[k]) - float(out[k])) <= 1e-9 * max(1.0, abs(float(out[k]))) for k in ("success_rate", "mean_return", "mean_length"))
                    except (KeyError, ValueError):
                        continue
                    if same:
                        for k in ("route_completion", "mean_cost"):
                            if k not in out and r.get(k):
                                out[k] = float(r[k])
                        out["from_metrics_csv"] = dict(expert_involved_steps=int(r["expert_involved_steps"]), keys=["route_completion", "mean_cost"])
    return out, None, cmd


def native_expert_eval(aim, path, sample, seed, split, density, episodes):
    """`aim expert eval` of the same expert file, where this aim binary reads expert files."""
    cmd = [aim, "expert", "eval", "--env", ENV_ID, "--expert", ("sampled:" if sample else "") + path,
           "--split", split, "--episodes", str(episodes), "--json"]
    if sample:
        cmd += ["--expert-seed", str(seed)]
    if density != NATIVE_DENSITY:
        cmd += ["--traffic-density", str(density)]
    t0 = time.time()
    try:
        p = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as e:
        return None, f"cannot run {aim}: {e}", cmd
    if p.returncode != 0:
        return None, f"`{' '.join(cmd)}` failed ({p.returncode}; an aim binary older than expert files?): {p.stderr.strip()[-400:]}", cmd
    try:
        out = json.loads([ln for ln in p.stdout.splitlines() if ln.strip().startswith("{")][-1])
    except (IndexError, json.JSONDecodeError):
        return None, f"`{' '.join(cmd)}` printed no JSON", cmd
    out["wall_s"] = time.time() - t0
    return out, None, cmd


def native_episodes(aim, run_dir, checkpoint, seeds):
    """Per-episode native figures: one `aim eval --episodes 1 --seed S` per seed (fast)."""
    rows = []
    for s in seeds:
        p = subprocess.run([aim, "eval", "--run", run_dir, "--checkpoint", checkpoint, "--episodes", "1", "--seed", str(s), "--json"],
                           capture_output=True, text=True)
        if p.returncode != 0:
            return None
        try:
            o = json.loads([ln for ln in p.stdout.splitlines() if ln.strip().startswith("{")][-1])
        except (IndexError, json.JSONDecodeError):
            return None
        rows.append({"seed": s, "success": o["success_rate"] > 0.5, "return": o["mean_return"], "length": int(o["mean_length"])})
    return rows


# ---------------------------------------------------------------- output

KEYS = [("success_rate", "success rate"), ("route_completion", "route completion"), ("crash_rate", "crash rate (vehicle or object)"),
        ("crash_vehicle_rate", "  crash vehicle"), ("crash_object_rate", "  crash object"), ("out_of_road_rate", "out-of-road rate"),
        ("mean_cost", "mean cost"), ("mean_return", "mean return"), ("mean_length", "mean length")]


def fmt(v):
    return "-" if v is None else f"{v:.3f}"


def print_text(res):
    print(f"policy: {res['policy']}  ({res['network']})")
    s = res["setup"]
    print(f"real simulator: metadrive-simulator {res['real_meta']['metadrive']} SafeMetaDriveEnv, maps {s['start']}-{s['start'] + s['count'] - 1} "
          f"({s['split']} split), episodes from seed {s['eval_seed_start']}, traffic density {s['density']}, accident prob {ACCIDENT_PROB}, horizon {HORIZON}")
    for n in s.get("notes", []) + res.get("notes", []):
        print(f"note: {n}")
    if res.get("native_command"):
        print(f"native: {res['native_command']}")
    chk = res["real_meta"]["scenario_check"]
    if chk["checked"]:
        bad = chk["mismatched"]
        print(f"scenario check against fixtures/metadrive: {chk['checked'] - len(bad)}/{chk['checked']} maps identical (spawn, engine force, objects, traffic)")
        for m in bad[:10]:
            print(f"  map {m['map']}: {m['why']}")
    print()
    per = res.get("native_episodes")
    head = f"{'ep':>3} {'map':>5} {'real: end':12} {'len':>5} {'route':>6} {'crash':>5} {'cost':>7} {'return':>9}"
    print(head + (f"   {'native: ok':>10} {'len':>5} {'return':>9}" if per else ""))
    for j, r in enumerate(res["real_episodes"]):
        line = f"{r['episode']:3d} {r['map']:5d} {r['end']:12} {r['length']:5d} {r['route_completion']:6.3f} {('yes' if r['crash'] else 'no'):>5} {r['cost']:7.1f} {r['return']:9.2f}"
        if per:
            n = per[j]
            line += f"   {('success' if n['success'] else '-'):>10} {n['length']:5d} {n['return']:9.2f}"
        print(line)
    if per:
        a = res["per_episode_agreement"]
        print(f"success outcome agrees on {a['success_agree']}/{a['episodes']} maps; mean |length difference| {a['mean_abs_length_diff']:.1f} steps")
    print()
    real, nat = res["real"], res.get("native")
    if nat is not None or res.get("native_error"):
        print(f"{'':32}{'native':>10}{'real':>10}{'real-nat':>10}")
        for k, label in KEYS:
            nv = nat.get(k) if nat else None
            rv = real.get(k)
            d = None if nv is None or rv is None else rv - nv
            print(f"{label:32}{fmt(nv):>10}{fmt(rv):>10}{('' if d is None else f'{d:+.3f}'):>10}")
        if nat and nat.get("from_metrics_csv"):
            print(f"(native route completion and cost: the run's metrics.csv row at {nat['from_metrics_csv']['expert_involved_steps']} expert-involved steps, the same success/return/length)")
        if res.get("native_error"):
            print(f"native figures: {res['native_error']}")
        if nat is not None:
            print(f"success difference (real - native): {real['success_rate'] - nat['success_rate']:+.3f}")
    else:
        for k, label in KEYS:
            print(f"{label:32}{fmt(real.get(k)):>10}")
    m = res["real_meta"]
    sps = m["steps_per_s"]
    print(f"\nreal: {m['steps']} steps in {m['wall_s']:.1f} s ({'-' if sps is None else f'{sps:.0f}'} steps/s while stepping)"
          + (f"; native eval {nat['wall_s']:.1f} s" if nat else ""))


def main():
    ap = argparse.ArgumentParser(description="Evaluate a natively trained MetaDrive policy in the real metadrive-simulator 0.4.3 (AIM test split).",
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("run_dir", nargs="?", help="an `aim train` run directory on MetaDrive-Safe-v0")
    ap.add_argument("--checkpoint", choices=["best", "last"], default="best")
    ap.add_argument("--expert", metavar="FILE", help="an aim-expert/1 safetensors file instead of a run directory")
    ap.add_argument("--sample", action="store_true", help="--expert: sample mean + exp(log_std) * N(0,1), clipped")
    ap.add_argument("--seed", type=int, default=0, help="--expert --sample: numpy seed of the draws (default 0)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--eval-seed", type=int, default=None, help="first evaluation seed (default: the run's eval_seed_start, 0 for an expert); episode i runs map start + ((S + i - start) mod 50)")
    ap.add_argument("--split", choices=["train", "test"], default=None, help="--expert: the maps, test (default, 1000-1049) or train (100-149)")
    ap.add_argument("--traffic-density", type=float, default=None, help="--expert: traffic density (default 0.05, as the native env)")
    ap.add_argument("--aim", default=os.path.join(REPO, "target", "release", "aim"), help="the aim binary for the native figures")
    ap.add_argument("--no-native", action="store_true", help="skip the native evaluation")
    ap.add_argument("--json", action="store_true", help="print one JSON object (everything else goes to stderr)")
    args = ap.parse_args()

    if (args.run_dir is None) == (args.expert is None):
        ap.error("give a run directory or --expert FILE (one of them)")
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if args.run_dir is not None and args.sample:
        ap.error("--sample is for --expert (a run's policy is deterministic)")

    # Under --json, the simulator's own output (Python or C++) goes to stderr; the JSON to stdout.
    out = sys.stdout
    if args.json:
        sys.stdout.flush()
        out = os.fdopen(os.dup(1), "w")
        os.dup2(2, 1)
        sys.stdout = sys.stderr
    try:
        res = evaluate(args)
    except Refused as e:
        print(f"real-metadrive-eval: {e}", file=sys.stderr)
        return 2
    if args.json:
        out.write(json.dumps(res) + "\n")
        out.flush()
    else:
        print_text(res)
    return 0


def evaluate(args):
    try:
        import numpy  # noqa: F401  (comes with metadrive-simulator)
    except ModuleNotFoundError:
        raise Refused(f"numpy is missing from {sys.executable}: install metadrive-simulator==0.4.3 in a venv and run the script with its python (see scripts/README-real-metadrive.md)")
    res = {}
    if args.run_dir is not None:
        run = os.path.abspath(args.run_dir)
        cfg_path = os.path.join(run, "config.toml")
        if not os.path.exists(cfg_path):
            raise Refused(f"{run}: no config.toml (not an `aim train` run directory)")
        cfg = load_toml(cfg_path)
        setup = env_setup_from_run(cfg, run)
        if args.split is not None or args.traffic_density is not None:
            raise Refused("--split and --traffic-density are for --expert; a run's maps and density come from its config.toml (as for `aim eval`)")
        ckpt = os.path.join(run, f"{args.checkpoint}.safetensors")
        if not os.path.exists(ckpt):
            raise Refused(f"{ckpt} does not exist")
        actor = load_policy_checkpoint(ckpt)
        res.update(policy=ckpt, method=cfg.get("method"), run=run, checkpoint=args.checkpoint)
    else:
        setup = dict(split=args.split or "test", density=NATIVE_DENSITY if args.traffic_density is None else args.traffic_density,
                     with_others=False, eval_seed_start=0, notes=[])
        setup["start"], setup["count"] = SPLITS[setup["split"]]
        actor = load_expert(args.expert, args.sample, args.seed)
        res.update(policy=os.path.abspath(args.expert), sampled=args.sample, sample_seed=args.seed if args.sample else None)
    if args.eval_seed is not None:
        setup["eval_seed_start"] = args.eval_seed
    if not 0.0 <= setup["density"] <= 1.0:
        raise Refused(f"traffic density {setup['density']} is not in [0, 1]")
    res["network"] = actor.describe()
    res["setup"] = setup
    summary, rows, meta = run_real(actor, setup, args.episodes, progress=True)
    res.update(real=summary, real_episodes=rows, real_meta=meta)
    if args.expert is not None and not args.no_native:
        if args.eval_seed not in (None, 0):
            res["native_error"] = "not run: `aim expert eval --split` runs the split's maps in order from its first, so --eval-seed has no native counterpart"
        else:
            nat, err, cmd = native_expert_eval(args.aim, os.path.abspath(args.expert), args.sample, args.seed, setup["split"], setup["density"], args.episodes)
            res["native_command"] = " ".join(cmd)
            if nat is not None:
                res["native"] = nat
                res["success_difference"] = summary["success_rate"] - nat["success_rate"]
                if args.sample:
                    res.setdefault("notes", []).append("sampled: the native and real runs draw different noise (SplitMix64 vs numpy), so only the figures, not the episodes, compare")
            else:
                res["native_error"] = err
    if args.run_dir is not None and not args.no_native:
        nat, err, cmd = native_eval(args.aim, res["run"], args.checkpoint, args.episodes, args.eval_seed)
        res["native_command"] = " ".join(cmd)
        if nat is not None:
            res["native"] = nat
            res["success_difference"] = summary["success_rate"] - nat["success_rate"]
        else:
            res["native_error"] = err
        if nat is not None:
            seeds = [r["seed"] for r in rows]
            per = native_episodes(args.aim, res["run"], args.checkpoint, seeds)
            if per is not None:
                res["native_episodes"] = per
                res["per_episode_agreement"] = dict(
                    episodes=len(per), success_agree=sum(int(a["success"] == b["success"]) for a, b in zip(rows, per)),
                    mean_abs_length_diff=sum(abs(a["length"] - b["length"]) for a, b in zip(rows, per)) / max(len(per), 1))
    return res


if __name__ == "__main__":
    sys.exit(main())
