"""Crash-safe, pickle-free training checkpoints that resume to the same weights, bit for bit.

A checkpoint is one folder, ``checkpoints/step_<timesteps>/``, written under a temporary name
and renamed into place only when complete, so a kill leaves either a whole checkpoint or none:

=============================  ==============================================================
``policy.json``,               the policy at that step, in the safe policy format of
``policy.safetensors``         :mod:`~clutch_gym.training.policy_io` (with normalisation)
``state.safetensors``          every array of the training state: optimizer moments, the
                               torch and numpy RNG states, SB3's last observation and episode
                               starts, VecNormalize's running returns, the vector env's state
                               arrays
``state.json``                 the scalars: timesteps, update and episode counters, optimizer
                               hyperparameters, generator states (the env's and the spaces'
                               PCG64, numpy's legacy MT19937, Python's ``random``), SB3's
                               episode-info buffer
``manifest.json``              SHA-256 of every file (written last; checked on resume)
=============================  ==============================================================

Checkpoints are taken at rollout boundaries (after an update, before the next rollout), the
only point where SB3's rollout buffer is empty, so the state above is all there is: a run
resumed from step k continues exactly as the uninterrupted run did from step k.
"""

from __future__ import annotations

import json
import random
import re
import shutil
from collections import deque
from pathlib import Path

import numpy as np

from clutch_gym.files import atomic_write_json, replace_dir, temporary_dir
from clutch_gym.training import policy_io

STATE_ARRAYS = "state.safetensors"
STATE_JSON = "state.json"
_STEP_DIR = re.compile(r"step_(\d+)")


def checkpoint_name(timesteps: int) -> str:
    return f"step_{int(timesteps):012d}"


def _vec_layers(venv):
    """(VecNormalize or None, the clutch SB3 adapter) of a (possibly normalised) SB3 VecEnv."""
    from stable_baselines3.common.vec_env import VecNormalize

    norm = venv if isinstance(venv, VecNormalize) else None
    return norm, (venv.venv if norm is not None else venv)


def _plain_state(obj, prefix: str, arrays: dict, scalars: dict) -> None:
    """Every ndarray and every bool/int/float attribute of ``obj`` (its mutable state)."""
    for name, value in vars(obj).items():
        if isinstance(value, np.ndarray) and value.dtype != object:
            arrays[f"{prefix}.{name}"] = value
        elif isinstance(value, (bool, int, float, np.bool_, np.integer, np.floating)):
            scalars[f"{prefix}.{name}"] = value.item() if isinstance(value, np.generic) else value


def _restore_plain(obj, prefix: str, arrays: dict, scalars: dict, where: Path) -> None:
    for key, value in arrays.items():
        if not key.startswith(prefix + "."):
            continue
        name = key[len(prefix) + 1:]
        current = getattr(obj, name, None)
        if current is None:                 # e.g. the adapter's pending actions
            setattr(obj, name, value.copy())
            continue
        if not isinstance(current, np.ndarray) or current.shape != value.shape:
            raise policy_io.PolicyFileError(
                f"{where}: {key} has shape {value.shape}, the environment "
                f"{getattr(current, 'shape', None)}; the checkpoint is from another config")
        if not np.array_equal(current, value):   # constants (read-only views) are equal
            current[...] = value
    for key, value in scalars.items():
        if key.startswith(prefix + "."):
            setattr(obj, key[len(prefix) + 1:], value)


def _env_state(venv) -> tuple[dict, dict]:
    norm, adapter = _vec_layers(venv)
    arrays: dict = {}
    scalars: dict = {}
    _plain_state(adapter.venv.core, "core", arrays, scalars)
    _plain_state(adapter.venv, "vector", arrays, scalars)
    _plain_state(adapter, "adapter", arrays, scalars)
    scalars = {"plain": scalars, "adapter_seeds": list(adapter._seeds),
               "vector_rng": adapter.venv.np_random.bit_generator.state}
    rows = getattr(adapter.venv, "_row_rngs", None)  # one generator per row (vector_env.py)
    if rows is not None:
        scalars["row_rngs"] = [g.bit_generator.state for g in rows]
    if norm is not None:
        arrays["vecnormalize.returns"] = np.asarray(norm.returns, np.float64)
        for name in ("old_obs", "old_reward"):
            value = getattr(norm, name, None)
            if isinstance(value, np.ndarray):
                arrays[f"vecnormalize.{name}"] = value
    return arrays, scalars


def _restore_env(venv, arrays: dict, scalars: dict, where: Path) -> None:
    norm, adapter = _vec_layers(venv)
    plain = scalars["plain"]
    _restore_plain(adapter.venv.core, "core", arrays, plain, where)
    _restore_plain(adapter.venv, "vector", arrays, plain, where)
    _restore_plain(adapter, "adapter", arrays, plain, where)
    adapter._seeds = list(scalars["adapter_seeds"])
    adapter.venv.np_random.bit_generator.state = scalars["vector_rng"]
    if "row_rngs" in scalars:
        rngs = []
        for state in scalars["row_rngs"]:
            if state.get("bit_generator") != "PCG64":
                raise policy_io.PolicyFileError(
                    f"{where}: row generator {state.get('bit_generator')!r}, expected PCG64")
            g = np.random.Generator(np.random.PCG64())
            g.bit_generator.state = state
            rngs.append(g)
        adapter.venv._row_rngs = rngs
    if norm is not None:
        norm.returns = arrays["vecnormalize.returns"].copy()
        for name in ("old_obs", "old_reward"):
            if f"vecnormalize.{name}" in arrays:
                setattr(norm, name, arrays[f"vecnormalize.{name}"].copy())


def _optimizer_state(optimizer) -> tuple[dict, dict]:
    state = optimizer.state_dict()
    tensors = {}
    for index, entry in state["state"].items():
        for key, value in entry.items():
            tensors[f"optimizer.{index}.{key}"] = value
    return tensors, {"param_groups": state["param_groups"]}


def _restore_optimizer(optimizer, tensors: dict, scalars: dict) -> None:
    state: dict = {}
    for key, value in tensors.items():
        if key.startswith("optimizer."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": state, "param_groups": scalars["param_groups"]})


def _rng_state() -> tuple[dict, dict]:
    import torch

    kind, key, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    tensors = {"rng.torch": torch.get_rng_state()}
    arrays = {"rng.numpy_key": np.asarray(key, dtype=np.int64)}   # uint32 words
    scalars = {"numpy": [kind, int(pos), int(has_gauss), float(cached)],
               "python": [version, list(internal), gauss_next]}
    return {**tensors, **{k: torch.from_numpy(v.copy()) for k, v in arrays.items()}}, scalars


def _restore_rng(tensors: dict, scalars: dict) -> None:
    import torch

    torch.set_rng_state(tensors["rng.torch"])
    kind, pos, has_gauss, cached = scalars["numpy"]
    np.random.set_state((kind, tensors["rng.numpy_key"].numpy().astype(np.uint32), pos,
                         has_gauss, cached))
    version, internal, gauss_next = scalars["python"]
    random.setstate((version, tuple(internal), gauss_next))


def _space_rngs(model) -> dict:
    """SB3 seeds the model's spaces (off-policy warm-up samples them; PPO does not, but a
    resumed run should not depend on that)."""
    return {name: space._np_random.bit_generator.state
            for name, space in (("action", model.action_space),
                                ("observation", model.observation_space))
            if getattr(space, "_np_random", None) is not None}


def _model_scalars(model) -> dict:
    return {"space_rngs": _space_rngs(model), "num_timesteps": int(model.num_timesteps),
            "n_updates": int(model._n_updates),
            "episode_num": int(model._episode_num),
            "current_progress_remaining": float(model._current_progress_remaining),
            "ep_info_buffer": [{k: float(v) for k, v in e.items()}
                               for e in (model.ep_info_buffer or [])],
            "ep_success_buffer": [bool(v) for v in (model.ep_success_buffer or [])]}


def save_checkpoint(ckpt_dir: str | Path, model, env_kwargs: dict | None = None,
                    extra: dict | None = None) -> Path:
    """Write the complete training state of ``model`` (SB3 PPO on a clutch VecEnv) as
    ``ckpt_dir/step_<timesteps>/``, atomically; ``extra``: JSON-able bookkeeping (wall time)
    returned by :func:`read_extra`."""
    import torch
    from safetensors.torch import save_file

    ckpt_dir = Path(ckpt_dir)
    final = ckpt_dir / checkpoint_name(model.num_timesteps)
    tmp = temporary_dir(final)
    try:
        venv = model.get_env()
        norm, _ = _vec_layers(venv)
        normalization = policy_io.Normalization.from_vecnormalize(norm) if norm else None
        policy_io.write_policy_files(tmp, model.policy, normalization, env_kwargs)
        opt_tensors, opt_scalars = _optimizer_state(model.policy.optimizer)
        rng_tensors, rng_scalars = _rng_state()
        env_arrays, env_scalars = _env_state(venv)
        env_arrays["model._last_obs"] = np.asarray(model._last_obs)
        env_arrays["model._last_episode_starts"] = np.asarray(model._last_episode_starts)
        tensors = {**opt_tensors, **rng_tensors,
                   **{f"np.{k}": torch.from_numpy(np.ascontiguousarray(v).copy())
                      for k, v in env_arrays.items()}}
        save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp / STATE_ARRAYS))
        atomic_write_json(tmp / STATE_JSON, {"model": _model_scalars(model),
                                             "optimizer": opt_scalars, "rng": rng_scalars,
                                             "env": env_scalars, "extra": extra or {}})
        policy_io.write_manifest(tmp)
        replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def find_checkpoints(ckpt_dir: str | Path) -> tuple[Path | None, list[tuple[Path, str]]]:
    """The newest complete checkpoint (None if none) and the newer ones skipped, with why."""
    ckpt_dir = Path(ckpt_dir)
    found = []
    for path in ckpt_dir.glob("step_*"):
        m = _STEP_DIR.fullmatch(path.name)
        if m and path.is_dir() and not path.is_symlink():
            found.append((int(m.group(1)), path))
    skipped = []
    for _, path in sorted(found, reverse=True):
        try:
            policy_io.verify_manifest(path, required=(policy_io.SPEC, policy_io.WEIGHTS,
                                                      STATE_ARRAYS, STATE_JSON))
        except policy_io.PolicyFileError as exc:
            skipped.append((path, str(exc)))
            continue
        return path, skipped
    return None, skipped


def restore_checkpoint(path: str | Path, model) -> None:
    """Load a checkpoint folder (verified by :func:`find_checkpoints`) into a freshly built
    ``model`` whose env was made from the same config."""
    from safetensors.torch import load_file

    path = Path(path)
    policy_io.verify_manifest(path, required=(policy_io.SPEC, policy_io.WEIGHTS,
                                              STATE_ARRAYS, STATE_JSON))
    spec, tensors = policy_io.read_policy_files(path)
    state = {k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}
    model.policy.load_state_dict(state, strict=True)
    venv = model.get_env()
    norm, _ = _vec_layers(venv)
    normalization = policy_io.normalization_from(spec, tensors)
    if norm is not None and normalization is not None:
        normalization.apply_to(norm)
    arrays = load_file(str(path / STATE_ARRAYS), device="cpu")
    scalars = json.loads((path / STATE_JSON).read_text(encoding="utf-8"))
    _restore_optimizer(model.policy.optimizer, arrays, scalars["optimizer"])
    env_arrays = {k[3:]: v.numpy() for k, v in arrays.items() if k.startswith("np.")}
    model._last_obs = env_arrays.pop("model._last_obs").copy()
    model._last_episode_starts = env_arrays.pop("model._last_episode_starts").copy()
    _restore_env(venv, env_arrays, scalars["env"], path)
    m = scalars["model"]
    model.num_timesteps = m["num_timesteps"]
    model._n_updates = m["n_updates"]
    model._episode_num = m["episode_num"]
    model._current_progress_remaining = m["current_progress_remaining"]
    model.ep_info_buffer = deque(m["ep_info_buffer"], maxlen=model._stats_window_size)
    model.ep_success_buffer = deque(m["ep_success_buffer"], maxlen=model._stats_window_size)
    for name, state in m.get("space_rngs", {}).items():
        getattr(model, f"{name}_space").np_random.bit_generator.state = state
    _restore_rng(arrays, scalars["rng"])   # last: building the model drew from them


def read_extra(path: str | Path) -> dict:
    return json.loads((Path(path) / STATE_JSON).read_text(encoding="utf-8")).get("extra", {})
