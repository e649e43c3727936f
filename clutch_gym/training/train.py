"""Train stable-baselines3 PPO on a clutch environment from a YAML config.

    clutch-gym train --config shipped:ppo_launch_upshift --out runs/ppo    # a shipped config
    clutch-gym train --config my_config.yaml --out runs/ppo
    clutch-gym train --config ... --out runs/ppo --resume      # continue after a kill

The config follows rl-baselines3-zoo (``n_envs``, ``normalize``, ``policy_kwargs``,
``lin_<x>`` schedules, ``n_timesteps``, ``env_kwargs``). Training steps the native batched
vector env through :class:`clutch_gym.envs.sb3.ClutchSB3VecEnv`, normalises with
``VecNormalize`` (statistics saved beside every model), evaluates the deterministic policy on
the paper's fixed temperature pairs, checkpoints every ``checkpoint_freq`` timesteps, logs to
TensorBoard (``OUT/tb``) and shows a progress bar. Same seed and config give the same policy
on the same machine (torch on one thread, every generator seeded).

Output folder (nothing in it is a pickle; see :mod:`clutch_gym.training.policy_io`):

- ``policy/`` -- the final policy folder (``policy.safetensors``, ``policy.json``,
  ``metadata.json``, ``evaluations.json``, ``manifest.json``); ``PPOAgent.load(OUT)`` reads it;
- ``best/`` -- the same for the best evaluation by mean return;
- ``checkpoints/step_<timesteps>/`` -- complete training states
  (:mod:`clutch_gym.training.checkpoint`), each written under a temporary name and renamed
  into place;
- ``evaluations.json``, ``metadata.json`` (command, config, seed, timesteps, wall time,
  versions, env-time share, what it resumed from), ``tb/``.

``--resume`` continues from the newest complete checkpoint (it says which, and why newer ones
were skipped) with every generator restored, so the resumed run ends with the same weights as
an uninterrupted one.
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from clutch_gym.files import atomic_write_json

REQUIRED_KEYS = {"env_id", "n_envs", "n_timesteps", "hyperparams"}
KNOWN_KEYS = REQUIRED_KEYS | {"seed", "policy", "normalize", "env_kwargs", "eval",
                              "checkpoint_freq", "torch_threads", "init_from"}


class ConfigError(ValueError):
    """A training config is invalid; the message names the file and key."""


#: training configs installed with the package, usable as ``--config shipped:<name>``
CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def shipped_configs() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def load_config(path: str | os.PathLike) -> dict:
    """Read and check a training config: a YAML path or ``shipped:<name>``."""
    text = os.fspath(path)
    if text.startswith("shipped:"):
        name = text[len("shipped:"):]
        if name not in shipped_configs():
            raise ConfigError(f"{text}: no shipped config of that name; shipped: "
                              f"{', '.join(shipped_configs())}")
        text = str(CONFIG_DIR / f"{name}.yaml")
    path = Path(text)
    try:
        cfg = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(cfg, dict):
        raise ConfigError(f"{path}: the config must be a mapping")
    missing = REQUIRED_KEYS - set(cfg)
    if missing:
        raise ConfigError(f"{path}: missing key(s) {sorted(missing)}")
    unknown = set(cfg) - KNOWN_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {sorted(unknown)}; known {sorted(KNOWN_KEYS)}")
    import clutch_gym

    if cfg["env_id"] not in clutch_gym.ENV_IDS:
        raise ConfigError(f"{path}: env_id {cfg['env_id']!r} is not one of "
                          f"{sorted(clutch_gym.ENV_IDS)}")
    for key in ("n_envs", "n_timesteps"):
        if not (isinstance(cfg[key], (int, float)) and cfg[key] >= 1):
            raise ConfigError(f"{path}: {key} must be a positive number, got {cfg[key]!r}")
    init = cfg.get("init_from")
    if init is not None:
        from clutch_gym.training import policy_io

        try:
            folder = policy_io.policy_folder(init)
        except policy_io.PolicyFileError as exc:
            raise ConfigError(f"{path}: init_from: {exc}") from None
        if not (folder / policy_io.MANIFEST).is_file():
            pickled = (Path(init) / "model.zip").is_file()
            raise ConfigError(f"{path}: init_from {init!r} is not a policy folder (no "
                              f"{policy_io.MANIFEST})" + (
                                  "; it holds an SB3 pickle: convert it once with `clutch-gym "
                                  "convert-policy --trust-pickle`" if pickled else ""))
    cfg = copy.deepcopy(cfg)
    cfg["_path"] = str(path)
    return cfg


def _schedule(value):
    """rl-zoo ``lin_<x>``: linear from x to 0 over training."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return value


def _hyperparams(cfg: dict) -> dict:
    hp = dict(cfg["hyperparams"])
    for key in ("learning_rate", "clip_range"):
        if key in hp:
            hp[key] = _schedule(hp[key])
    pk = hp.get("policy_kwargs")
    if isinstance(pk, str):
        m = re.fullmatch(r"\s*dict\((.*)\)\s*", pk, re.S)
        if not m:
            raise ConfigError(f"{cfg['_path']}: policy_kwargs must be a mapping or 'dict(...)'")
        call = ast.parse(f"f({m.group(1)})", mode="eval").body
        hp["policy_kwargs"] = {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
    return hp


def env_kwargs(cfg: dict) -> dict:
    """Environment keywords of the config, with the manoeuvre of its env id."""
    import clutch_gym

    kwargs = dict(cfg.get("env_kwargs") or {})
    kwargs["manoeuvre"] = clutch_gym.ENV_IDS[cfg["env_id"]][0]
    kwargs.setdefault("max_episode_steps", clutch_gym.ENV_IDS[cfg["env_id"]][1])
    for key in ("temperatures", "vehicle_randomization"):
        if isinstance(kwargs.get(key), dict):
            kwargs[key] = {k: tuple(v) for k, v in kwargs[key].items()}
    return kwargs


def make_training_env(cfg: dict, seed: int):
    from stable_baselines3.common.vec_env import VecNormalize

    from clutch_gym.envs.sb3 import ClutchSB3VecEnv

    venv = ClutchSB3VecEnv(num_envs=int(cfg["n_envs"]), **env_kwargs(cfg))
    venv.seed(seed)
    norm = cfg.get("normalize") or {}
    if norm:
        norm = dict(norm) if isinstance(norm, dict) else {}
        venv = VecNormalize(venv, **norm)
    return venv


def evaluate_policy_on_pairs(model, vecnorm, cfg: dict, pairs=None, seed: int = 0) -> dict:
    """Deterministic episodes of ``model`` on the single env at each fixed temperature pair."""
    import gymnasium as gym

    from clutch_gym.training.agent import PPOAgent

    kwargs = env_kwargs(cfg)
    kwargs.pop("max_episode_steps")
    kwargs.pop("manoeuvre")
    kwargs.pop("temperatures", None)
    kwargs.pop("vehicle_randomization", None)
    agent = PPOAgent.from_objects(model, vecnorm)
    out = {}
    from clutch_gym.eval.rollout import run_episode

    for pair in pairs or (cfg.get("eval") or {}).get("temperatures", ["80_80", "350_250"]):
        env = gym.make(cfg["env_id"], temperatures=pair, **kwargs)
        _, info, total = run_episode(env, agent, seed=seed)
        out[pair] = {"return": total, **info["metrics"]}   # NaN: a time not reached
    return out


def _versions() -> dict:
    import gymnasium
    import numba
    import stable_baselines3
    import torch

    import clutch_gym

    return {"python": platform.python_version(), "clutch_gym": clutch_gym.__version__,
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "gymnasium": gymnasium.__version__, "numpy": np.__version__,
            "numba": numba.__version__, "platform": platform.platform()}


def _atomic_json(path: Path, data) -> None:
    atomic_write_json(path, data, default=float)


def _normalization(vn):
    from clutch_gym.training.policy_io import Normalization

    return Normalization.from_vecnormalize(vn) if vn is not None else None


def train(config: str | os.PathLike, out: str | os.PathLike, resume: bool = False,
          n_timesteps: int | None = None, progress: bool = True, seed: int | None = None) -> Path:
    """Train (or resume) and return the output folder."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from clutch_gym.training import checkpoint, policy_io

    cfg = load_config(config)
    seed = int(cfg.get("seed", 0) if seed is None else seed)
    total = int(n_timesteps or cfg["n_timesteps"])
    out = Path(out)
    ckpt_dir = out / "checkpoints"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(int(cfg.get("torch_threads", 1)))
    set_random_seed(seed)
    env_kw = dict(cfg.get("env_kwargs") or {})

    latest = None
    if resume:
        latest, skipped = checkpoint.find_checkpoints(ckpt_dir)
        for path, why in skipped:
            print(f"skipping incomplete checkpoint {path}: {why}")
        if latest is None and list(ckpt_dir.glob("ppo_*_steps.zip")):
            raise ConfigError(f"{ckpt_dir}: only SB3 pickle checkpoints (ppo_*_steps.zip) of an "
                              "older clutch-gym; they cannot be resumed safely. Start a new run.")
        if latest is None:
            print(f"no complete checkpoint in {ckpt_dir}; starting from step 0")
    venv = make_training_env(cfg, seed)
    init = cfg.get("init_from") if latest is None else None
    if init:
        # warm start (fine-tuning): a policy folder's weights and normalisation statistics as
        # the starting point, this config's hyperparameters and schedule from step 0
        init_policy = policy_io.load_policy(init)
        if isinstance(venv, VecNormalize) and init_policy.normalization is not None:
            init_policy.normalization.apply_to(venv)
    model = PPO(cfg.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", verbose=0,
                tensorboard_log=str(out / "tb"), **_hyperparams(cfg))
    if init:
        model.policy.load_state_dict(init_policy.policy.state_dict(), strict=True)
        print(f"starting from the weights of {init}")
    if latest is not None:
        checkpoint.restore_checkpoint(latest, model)
        print(f"resuming from {latest} at {model.num_timesteps} timesteps")
    evaluations_path = out / "evaluations.json"
    evaluations = json.loads(evaluations_path.read_text()) if (
        latest is not None and evaluations_path.exists()) else []
    # evaluations after the checkpoint belong to the killed run's lost steps: redone below
    evaluations = [e for e in evaluations if e["timesteps"] <= model.num_timesteps]
    meta_path = out / "metadata.json"
    previous_wall = checkpoint.read_extra(latest).get("wall_time_s", 0.0) if latest else 0.0

    class Timing(BaseCallback):
        """Splits wall time into env stepping (inside VecEnv.step) and the rest."""

        def __init__(self):
            super().__init__()
            self.env_time = 0.0

        def _on_training_start(self):
            base = self.training_env
            inner = base.venv if isinstance(base, VecNormalize) else base
            original = inner.step_wait
            cb = self

            def timed():
                t0 = time.perf_counter()
                result = original()
                cb.env_time += time.perf_counter() - t0
                return result

            inner.step_wait = timed

        def _on_step(self):
            return True

    def crossed(freq: int, before: int, now: int) -> bool:
        return freq > 0 and now // freq > before // freq

    class AtRolloutBoundary(BaseCallback):
        """Evaluation and checkpoints, both between an update and the next rollout: the one
        point where the training state is small enough to save whole, and where a resumed
        run therefore meets the same state as the uninterrupted one."""

        def __init__(self, eval_freq: int, ckpt_freq: int):
            super().__init__()
            self.eval_freq, self.ckpt_freq = eval_freq, ckpt_freq
            self.best = max((e["mean_return"] for e in evaluations), default=-np.inf)
            self.last = None

        def _on_training_start(self):
            self.last = self.num_timesteps

        def _on_training_end(self):
            self._on_rollout_start()     # the last update's evaluation and checkpoint

        def _on_rollout_start(self):
            now = self.num_timesteps
            if now == self.last:
                return
            if crossed(self.eval_freq, self.last, now):
                self._evaluate()
            if crossed(self.ckpt_freq, self.last, now):
                checkpoint.save_checkpoint(ckpt_dir, self.model, env_kw, extra={
                    "wall_time_s": previous_wall + time.perf_counter() - start})
            self.last = now

        def _on_step(self):
            return True

        def _evaluate(self):
            vn = self.model.get_vec_normalize_env()
            result = evaluate_policy_on_pairs(self.model, vn, cfg)
            mean_return = float(np.mean([r["return"] for r in result.values()]))
            success = float(np.mean([r["success"] for r in result.values()]))
            self.logger.record("eval/mean_return", mean_return)
            self.logger.record("eval/success_rate", success)
            for pair, r in result.items():
                self.logger.record(f"eval/{pair}/jerk_rms", r["jerk_rms_m_s3"])
                if r["engagement_time_s"] is not None:
                    self.logger.record(f"eval/{pair}/launch_time", r["engagement_time_s"])
            evaluations.append({"timesteps": int(self.num_timesteps),
                                "mean_return": mean_return, "success_rate": success,
                                "pairs": result})
            _atomic_json(evaluations_path, evaluations)
            if mean_return > self.best:
                self.best = mean_return
                policy_io.save_policy(out / "best", self.model.policy, _normalization(vn),
                                      env_kw, extra_json={"evaluation.json": evaluations[-1]})

    timing = Timing()
    eval_cfg = cfg.get("eval") or {}
    callbacks = [timing, AtRolloutBoundary(int(eval_cfg.get("freq") or 0),
                                           int(cfg.get("checkpoint_freq", 100_000)))]
    remaining = max(total - model.num_timesteps, 0)
    start = time.perf_counter()
    model.learn(remaining, callback=CallbackList(callbacks), progress_bar=progress,
                reset_num_timesteps=latest is None, tb_log_name="ppo")
    wall = time.perf_counter() - start
    vn = model.get_vec_normalize_env()
    meta = {
        "command": " ".join(["python"] + sys.orig_argv[1:]),
        "config_file": cfg["_path"],
        "config": {k: v for k, v in cfg.items() if not k.startswith("_")},
        "seed": seed,
        "timesteps": int(model.num_timesteps),
        "wall_time_s": previous_wall + wall,
        "wall_time_this_run_s": wall,
        "env_step_time_s": timing.env_time,
        "env_time_fraction": timing.env_time / wall if wall > 0 else None,
        "resumed_from": str(latest) if latest else None,
        "initialised_from": cfg.get("init_from"),
        "versions": _versions(),
    }
    policy_io.save_policy(out / "policy", model.policy, _normalization(vn), env_kw,
                          extra_json={"metadata.json": meta, "evaluations.json": evaluations})
    _atomic_json(meta_path, meta)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="clutch-gym train", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True)
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="run folder: checkpoints/, the final policy/ and metadata.json "
                             "(created if missing)")
    parser.add_argument("--resume", action="store_true",
                        help="continue from the latest checkpoint in --out (PPO)")
    parser.add_argument("--timesteps", type=int, default=None,
                        help="total environment steps (default: the config's n_timesteps)")
    parser.add_argument("--seed", type=int, default=None,
                        help="random seed (default: the config's seed, else 0)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    from clutch_gym.training.policy_io import PolicyFileError

    try:
        out = train(args.config, args.out, args.resume, args.timesteps, not args.no_progress,
                    args.seed)
    except (ConfigError, PolicyFileError) as exc:
        print(f"clutch-gym train: {exc}", file=sys.stderr)
        return 2
    meta = json.loads((out / "metadata.json").read_text())
    print(f"trained {meta['timesteps']} timesteps in {meta['wall_time_s']:.0f} s "
          f"(env stepping {100 * (meta['env_time_fraction'] or 0):.1f} % of wall); "
          f"policy in {out}/policy")
    return 0


if __name__ == "__main__":
    sys.exit(main())
