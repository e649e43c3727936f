"""Train stable-baselines3 PPO (or SAC, sb3-contrib TQC) on a clutch environment from a YAML config.

    clutch-gym train --config shipped:ppo_launch_upshift --out runs/ppo    # a shipped config
    clutch-gym train --config my_config.yaml --out runs/ppo
    clutch-gym train --config ... --out runs/ppo --resume      # continue after a kill

Two config formats:

- clutch-gym's (``configs/*.yaml``): ``env_id``, ``n_envs``, ``n_timesteps``, ``policy``,
  ``normalize``, ``env_kwargs``, ``hyperparams`` (to the algorithm), ``eval``,
  ``checkpoint_freq``, ``init_from``, ``algo`` (ppo, sac, tqc; default ppo);
- rl_zoo3's (``hyperparams/*.yml``, e.g. ``--config shipped:ppo``): the env id as the
  top-level key, its ``n_envs``, ``n_timesteps``, ``policy``, ``normalize`` (bool, mapping or
  ``"dict(...)"``, VecNormalize's gamma set to the algorithm's as zoo does), ``env_kwargs``
  and the algorithm's hyperparameters inline; ``--env ID`` picks the entry when the file
  holds several, and ``--algo`` names the algorithm (default: the file's stem when it is one,
  as in zoo's ``hyperparams/<algo>.yml``, else ppo). ``env_wrapper``, ``frame_stack``,
  ``callback`` and the like are refused (the native vector env is not wrapped).

Env ids may carry the ``clutch_gym:`` prefix. Both formats read ``lin_<x>`` schedules and
``policy_kwargs`` as a mapping or ``"dict(...)"`` of literals (activations as ``nn.ReLU``
and the like).

PPO runs checkpoint and resume bit for bit (below). SAC and TQC do not resume: their replay
buffer (up to ``buffer_size`` transitions) is not checkpointed, and a run restarted without
it would not be the same run, so ``--resume`` is refused for them; and their ``policy/`` and
``best/`` hold SB3's ``model.zip`` + ``vecnormalize.pkl`` + ``metadata.json`` (pickles: the
benchmark reads them as ``NAME=sac:OUT`` with ``--trust-pickle``), not the pickle-free format,
which covers PPO's ActorCriticPolicy only. Training steps the native batched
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

import ast
import copy
import json
import math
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
                              "checkpoint_freq", "torch_threads", "init_from", "algo"}
#: algorithms ``clutch-gym train`` trains (module, class)
TRAIN_ALGOS = {"ppo": ("stable_baselines3", "PPO"), "sac": ("stable_baselines3", "SAC"),
               "tqc": ("sb3_contrib", "TQC")}
#: rl_zoo3 keys handled outside the algorithm's keywords
ZOO_KEYS = {"n_envs", "n_timesteps", "policy", "normalize", "env_kwargs"}
#: rl_zoo3 keys clutch-gym train cannot honour (it steps the native, unwrapped vector env)
ZOO_UNSUPPORTED = ("env_wrapper", "vec_env_wrapper", "frame_stack", "callback",
                   "monitor_kwargs", "replay_buffer_class", "normalize_kwargs")
ENV_PREFIX = "clutch_gym:"


class ConfigError(ValueError):
    """A training config is invalid; the message names the file and key."""


#: training configs installed with the package, usable as ``--config shipped:<name>``
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
#: rl_zoo3 hyperparameter files installed with the package (``--config shipped:ppo``)
ZOO_DIR = Path(__file__).resolve().parent / "hyperparams"


def _shipped() -> dict[str, Path]:
    found = {p.stem: p for p in ZOO_DIR.glob("*.yml")}
    found.update({p.stem: p for p in CONFIG_DIR.glob("*.yaml")})
    return found


def shipped_configs() -> list[str]:
    return sorted(_shipped())


def strip_env_prefix(env_id: str) -> str:
    """``clutch_gym:ClutchGym/Launch-v0`` -> ``ClutchGym/Launch-v0`` (gymnasium's module
    prefix, as in ``gymnasium.make("clutch_gym:...")``)."""
    return env_id[len(ENV_PREFIX):] if isinstance(env_id, str) and env_id.startswith(
        ENV_PREFIX) else env_id


def is_zoo_format(data) -> bool:
    """rl_zoo3's layout: no ``env_id`` key, every top-level value a mapping of hyperparameters
    with ``n_timesteps``."""
    return isinstance(data, dict) and bool(data) and "env_id" not in data and all(
        isinstance(v, dict) and "n_timesteps" in v for v in data.values())


def _zoo_normalize(value, gamma, where: str):
    from clutch_gym.training.models import parse_dict_string

    if value is None or value is False:
        return None
    if isinstance(value, str):
        try:
            value = parse_dict_string(value, where)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
    kwargs = dict(value) if isinstance(value, dict) else {"norm_obs": True,
                                                           "norm_reward": True}
    if gamma is not None:  # as rl_zoo3's _preprocess_normalization
        kwargs["gamma"] = gamma
    return kwargs


def from_zoo(data: dict, path: Path, env_id: str | None = None,
             algo: str | None = None) -> dict:
    """clutch-gym's config of one env entry of an rl_zoo3 hyperparameter file."""
    wanted = strip_env_prefix(env_id) if env_id else None
    entries = {strip_env_prefix(k): v for k, v in data.items()}
    if wanted is None:
        if len(entries) != 1:
            raise ConfigError(f"{path}: holds {', '.join(sorted(entries))}; pick one with --env")
        wanted = next(iter(entries))
    if wanted not in entries:
        raise ConfigError(f"{path}: no entry for env {wanted!r}; it holds "
                          f"{', '.join(sorted(entries))}")
    entry = dict(entries[wanted])
    bad = [k for k in ZOO_UNSUPPORTED if entry.get(k) not in (None, [], {})]
    if bad:
        raise ConfigError(f"{path}: {wanted}: {', '.join(bad)} not supported by clutch-gym "
                          "train (it trains on the native, unwrapped vector env)")
    for k in ZOO_UNSUPPORTED:
        entry.pop(k, None)
    hyper = {k: v for k, v in entry.items() if k not in ZOO_KEYS}
    cfg = {"env_id": wanted, "n_envs": entry.get("n_envs", 1),
           "n_timesteps": entry["n_timesteps"], "policy": entry.get("policy", "MlpPolicy"),
           "env_kwargs": entry.get("env_kwargs") or {}, "hyperparams": hyper,
           "algo": algo or (path.stem if path.stem in TRAIN_ALGOS else "ppo")}
    norm = _zoo_normalize(entry.get("normalize"), hyper.get("gamma"),
                          f"{path}: {wanted}: normalize")
    if norm is not None:
        cfg["normalize"] = norm
    if isinstance(cfg["env_kwargs"], str):
        from clutch_gym.training.models import parse_dict_string

        cfg["env_kwargs"] = parse_dict_string(cfg["env_kwargs"], f"{path}: env_kwargs")
    return cfg


def load_config(path: str | os.PathLike, env_id: str | None = None,
                algo: str | None = None) -> dict:
    """Read and check a training config: a YAML path or ``shipped:<name>``, in clutch-gym's
    format or rl_zoo3's (module docstring). ``env_id`` (``--env``): the entry of a zoo file,
    or replaces a clutch-gym config's ``env_id``; ``algo`` (``--algo``) overrides the file's."""
    text = os.fspath(path)
    if text.startswith("shipped:"):
        name = text[len("shipped:"):]
        if name not in shipped_configs():
            raise ConfigError(f"{text}: no shipped config of that name; shipped: "
                              f"{', '.join(shipped_configs())}")
        text = str(_shipped()[name])
    path = Path(text)
    try:
        cfg = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from None
    if not isinstance(cfg, dict):
        raise ConfigError(f"{path}: the config must be a mapping")
    zoo = is_zoo_format(cfg)
    if zoo:
        cfg = from_zoo(cfg, path, env_id, algo)
    elif env_id:
        cfg["env_id"] = env_id
    if algo:
        cfg["algo"] = algo
    missing = REQUIRED_KEYS - set(cfg)
    if missing:
        raise ConfigError(f"{path}: missing key(s) {sorted(missing)}")
    unknown = set(cfg) - KNOWN_KEYS
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {sorted(unknown)}; known {sorted(KNOWN_KEYS)}")
    import clutch_gym

    cfg["env_id"] = strip_env_prefix(cfg["env_id"])
    if cfg.get("algo", "ppo") not in TRAIN_ALGOS:
        raise ConfigError(f"{path}: algo {cfg['algo']!r} is not one clutch-gym train trains "
                          f"({', '.join(TRAIN_ALGOS)}); rl_zoo3 trains the others")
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
    if init is not None and cfg.get("algo", "ppo") != "ppo":
        raise ConfigError(f"{path}: init_from is for PPO (the policy folder format holds a PPO "
                          "policy)")
    cfg = copy.deepcopy(cfg)
    cfg["_path"] = str(path)
    cfg["_format"] = "rl_zoo3" if zoo else "clutch-gym"
    return cfg


def _schedule(value):
    """rl-zoo ``lin_<x>``: linear from x to 0 over training."""
    if isinstance(value, str) and value.startswith("lin_"):
        start = float(value[4:])
        return lambda progress_remaining: progress_remaining * start
    return value


def _kwarg_value(node, where: str):
    """A literal, or ``nn.<Activation>`` of the safe policy format's allow-list."""
    if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and \
            node.value.id in ("nn", "torch.nn"):
        from clutch_gym.training.policy_io import _activations

        allowed = _activations()
        if node.attr in allowed:
            return allowed[node.attr]
        raise ConfigError(f"{where}: nn.{node.attr} is not an allowed activation "
                          f"({', '.join(sorted(allowed))})")
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise ConfigError(f"{where}: {ast.unparse(node)!r} is not a literal") from None


def _hyperparams(cfg: dict) -> dict:
    hp = dict(cfg["hyperparams"])
    for key in ("learning_rate", "clip_range", "clip_range_vf"):
        if key in hp:
            hp[key] = _schedule(hp[key])
    if isinstance(hp.get("train_freq"), list):  # as rl_zoo3: [n, "step"] -> (n, "step")
        hp["train_freq"] = tuple(hp["train_freq"])
    pk = hp.get("policy_kwargs")
    if isinstance(pk, str):
        m = re.fullmatch(r"\s*dict\((.*)\)\s*", pk, re.S)
        if not m:
            raise ConfigError(f"{cfg['_path']}: policy_kwargs must be a mapping or 'dict(...)'")
        call = ast.parse(f"f({m.group(1)})", mode="eval").body
        where = f"{cfg['_path']}: policy_kwargs"
        hp["policy_kwargs"] = {kw.arg: _kwarg_value(kw.value, where) for kw in call.keywords}
    return hp


def algo_class(cfg: dict):
    """The SB3 / sb3-contrib class of the config's ``algo``."""
    import importlib

    algo = cfg.get("algo", "ppo")
    module, name = TRAIN_ALGOS[algo]
    try:
        return getattr(importlib.import_module(module), name)
    except ImportError:
        raise ConfigError(f"{cfg['_path']}: algo {algo} needs {module.replace('_', '-')}: "
                          "pip install 'clutch-gym[zoo]'") from None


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


def save_sb3_folder(folder: Path, model, vn, extra_json: dict) -> Path:
    """SB3's ``model.zip`` (+ ``vecnormalize.pkl``) and JSON files, as one folder swapped into
    place (a kill leaves the previous folder or the new one): SAC / TQC runs' output."""
    import shutil

    from clutch_gym.files import replace_dir, temporary_dir

    tmp = temporary_dir(folder)
    try:
        model.save(str(tmp / "model.zip"))
        if vn is not None:
            vn.save(str(tmp / "vecnormalize.pkl"))
        for name, data in extra_json.items():
            _atomic_json(tmp / name, data)
        replace_dir(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def train(config: str | os.PathLike, out: str | os.PathLike, resume: bool = False,
          n_timesteps: int | None = None, progress: bool = True, seed: int | None = None,
          env_id: str | None = None, algo: str | None = None) -> Path:
    """Train (or resume, PPO) and return the output folder. ``env_id`` / ``algo``: as
    :func:`load_config`'s."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecNormalize

    from clutch_gym.eval.rollout import metrics_with_none
    from clutch_gym.training import checkpoint, policy_io

    cfg = load_config(config, env_id, algo)
    algo = cfg.get("algo", "ppo")
    on_policy = algo == "ppo"
    if resume and not on_policy:
        raise ConfigError(f"{cfg['_path']}: --resume: {algo} runs do not resume (the replay "
                          "buffer is not checkpointed); start a new run")
    cls = algo_class(cfg)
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
    try:
        model = cls(cfg.get("policy", "MlpPolicy"), venv, seed=seed, device="cpu", verbose=0,
                    tensorboard_log=str(out / "tb"), **_hyperparams(cfg))
    except TypeError as exc:  # an unknown or misspelt hyperparameter
        raise ConfigError(f"{cfg['_path']}: hyperparameters for {algo}: {exc}") from None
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
                if not math.isnan(r["engagement_time_s"]):
                    self.logger.record(f"eval/{pair}/launch_time", r["engagement_time_s"])
            # JSON has no NaN: a time not reached is null there
            evaluations.append({"timesteps": int(self.num_timesteps),
                                "mean_return": mean_return, "success_rate": success,
                                "pairs": {p: metrics_with_none(r) for p, r in result.items()}})
            _atomic_json(evaluations_path, evaluations)
            if mean_return > self.best:
                self.best = mean_return
                if not on_policy:
                    save_sb3_folder(out / "best", self.model, vn, {
                        "evaluation.json": evaluations[-1],
                        "metadata.json": {"config": public_cfg}})
                    return
                policy_io.save_policy(out / "best", self.model.policy, _normalization(vn),
                                      env_kw, extra_json={"evaluation.json": evaluations[-1]})

    timing = Timing()
    eval_cfg = cfg.get("eval") or {}
    public_cfg = {k: v for k, v in cfg.items() if not k.startswith("_")}
    # off-policy runs take no checkpoints: they do not resume (module docstring)
    ckpt_freq = int(cfg.get("checkpoint_freq", 100_000)) if on_policy else 0
    callbacks = [timing, AtRolloutBoundary(int(eval_cfg.get("freq") or 0), ckpt_freq)]
    remaining = max(total - model.num_timesteps, 0)
    start = time.perf_counter()
    model.learn(remaining, callback=CallbackList(callbacks), progress_bar=progress,
                reset_num_timesteps=latest is None, tb_log_name=algo)
    wall = time.perf_counter() - start
    vn = model.get_vec_normalize_env()
    meta = {
        "command": " ".join(["python"] + sys.orig_argv[1:]),
        "config_file": cfg["_path"],
        "config": public_cfg,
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
    if on_policy:
        policy_io.save_policy(out / "policy", model.policy, _normalization(vn), env_kw,
                              extra_json={"metadata.json": meta,
                                          "evaluations.json": evaluations})
    else:
        save_sb3_folder(out / "policy", model, vn, {"metadata.json": meta,
                                                    "evaluations.json": evaluations})
    _atomic_json(meta_path, meta)
    return out


def main(argv=None) -> int:
    from clutch_gym.cli import Parser  # one-line usage errors, exit 2

    parser = Parser(prog="clutch-gym train", description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True,
                        help="a YAML file (clutch-gym's format or an rl_zoo3 hyperparameter "
                             f"file) or shipped:NAME ({', '.join(shipped_configs())})")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="run folder: checkpoints/, the final policy/ and metadata.json "
                             "(created if missing)")
    parser.add_argument("--env", default=None,
                        help="env id (clutch_gym: prefix allowed): the entry of an rl_zoo3 "
                             "file holding several; replaces a clutch-gym config's env_id")
    parser.add_argument("--algo", choices=tuple(TRAIN_ALGOS), default=None,
                        help="algorithm (default: the config's algo key, an rl_zoo3 file's "
                             "stem when it names one, else ppo)")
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
                    args.seed, env_id=args.env, algo=args.algo)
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
