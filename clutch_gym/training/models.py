"""Trained models from outside clutch-gym's own policy folders: SB3 / sb3-contrib zips, in
clutch-gym's layout or rl_zoo3's, as controllers (:class:`~clutch_gym.training.agent.SB3Agent`).

    agent = load_model_agent("logs/ppo/ClutchGym-LaunchUpshift-v0_1", algo="ppo",
                             trust_pickle=True)

Layouts found (:func:`locate`):

* a ``.zip`` file (SB3's ``model.save``); a ``vecnormalize.pkl`` beside it or in a zoo stats
  folder beside it is used;
* clutch-gym's: ``DIR/model.zip`` (+ ``vecnormalize.pkl``, ``metadata.json``) or a training run
  ``DIR/policy/model.zip`` (SAC and TQC runs of ``clutch-gym train``);
* rl_zoo3's run folder ``logs/<algo>/<EnvName>_<n>/`` holding ``<EnvName>.zip`` (the final
  model, preferred) or ``best_model.zip``, and the stats folder ``<EnvName>/`` with
  ``config.yml``, ``args.yml`` and ``vecnormalize.pkl`` (rl_zoo3's ``ExperimentManager``
  writes them so, ``<EnvName>`` being the env id with ``/`` replaced by ``-``); also the log
  folder ``logs/`` or ``logs/<algo>/`` (the latest run of the benchmark's env, as
  ``rl_zoo3.enjoy`` picks it).

The environment keywords the model was trained with come from zoo's ``config.yml``
``env_kwargs``, overridden by ``args.yml``'s ``env_kwargs`` (as ``rl_zoo3.enjoy`` does), or
from clutch-gym's ``metadata.json``. Both YAML files are read with a safe loader that knows
only the ``OrderedDict`` and tuple tags zoo writes; nothing in them is executed.

Every zip and ``vecnormalize.pkl`` is a pickle: they load only with ``trust_pickle=True``.
"""

from __future__ import annotations

import json
import os
import re
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from clutch_gym.training import policy_io

#: algorithm name -> (module, class)
ALGOS = {
    "ppo": ("stable_baselines3", "PPO"),
    "a2c": ("stable_baselines3", "A2C"),
    "sac": ("stable_baselines3", "SAC"),
    "td3": ("stable_baselines3", "TD3"),
    "ddpg": ("stable_baselines3", "DDPG"),
    "tqc": ("sb3_contrib", "TQC"),
    "trpo": ("sb3_contrib", "TRPO"),
    "recurrentppo": ("sb3_contrib", "RecurrentPPO"),
}
#: other spellings (``ppo_lstm`` is rl_zoo3's name of RecurrentPPO)
ALIASES = {"ppo_lstm": "recurrentppo", "recurrent_ppo": "recurrentppo"}
RECURRENT = frozenset({"recurrentppo"})
#: module of a zip's saved policy class -> algorithm, where that module belongs to one only
_POLICY_MODULES = {
    "stable_baselines3.sac.policies": "sac",
    "stable_baselines3.td3.policies": "td3",
    "sb3_contrib.tqc.policies": "tqc",
    "sb3_contrib.common.recurrent.policies": "recurrentppo",
}
#: observation length of the clutch envs by ``observe_temperature``
OBS_DIMS = {False: 14, True: 16}
ACTION_MODES = ("torque", "position")


class MissingNormalizationWarning(UserWarning):
    """A model was trained with VecNormalize and its statistics are not there."""


def algo_name(name: str) -> str | None:
    """The canonical algorithm name of ``name`` (case-insensitive), or None."""
    key = name.strip().lower()
    key = ALIASES.get(key, key)
    return key if key in ALGOS else None


def algo_class(algo: str):
    """The SB3 / sb3-contrib class of ``algo``; a one-line error if sb3-contrib is missing."""
    import importlib

    canonical = algo_name(algo)
    if canonical is None:
        raise policy_io.PolicyFileError(f"unknown algorithm {algo!r}; known: "
                                        f"{', '.join(ALGOS)}")
    module, cls = ALGOS[canonical]
    try:
        return getattr(importlib.import_module(module), cls)
    except ImportError:
        raise policy_io.PolicyFileError(
            f"algorithm {canonical} needs {module.replace('_', '-')}: pip install "
            "'clutch-gym[zoo]'") from None


def env_name(env_id: str) -> str:
    """rl_zoo3's (huggingface_sb3's) folder name of an env id: ``/`` replaced by ``-``."""
    return env_id.split(":", 1)[-1].replace("/", "-")


class _ZooLoader(yaml.SafeLoader):
    """SafeLoader plus the two Python tags rl_zoo3's ``yaml.dump`` writes into config.yml /
    args.yml (``OrderedDict``, tuple); any other Python tag becomes :class:`_Opaque`."""


class _Opaque:
    def __init__(self, tag: str):
        self.tag = tag

    def __repr__(self):
        return f"<YAML tag {self.tag} not read>"


def _ordered_dict(loader, node):
    args = loader.construct_sequence(node, deep=True)
    pairs = args[0] if args else []
    return {k: v for k, v in pairs}


_ZooLoader.add_constructor("tag:yaml.org,2002:python/object/apply:collections.OrderedDict",
                           _ordered_dict)
_ZooLoader.add_constructor("tag:yaml.org,2002:python/tuple",
                           lambda loader, node: tuple(loader.construct_sequence(node, deep=True)))
_ZooLoader.add_multi_constructor("tag:yaml.org,2002:python/",
                                 lambda loader, suffix, node: _Opaque(suffix))


def read_zoo_yaml(path: Path) -> dict:
    """A zoo ``config.yml`` / ``args.yml`` as a dict, read without executing anything."""
    try:
        data = yaml.load(Path(path).read_text(encoding="utf-8"), Loader=_ZooLoader)  # noqa: S506
    except yaml.YAMLError as exc:
        raise policy_io.PolicyFileError(f"{path}: not valid YAML: "
                                        f"{str(exc).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise policy_io.PolicyFileError(f"{path}: expected a mapping")
    return data


def parse_dict_string(text: str, where: str) -> dict:
    """``"dict(a=1, b=[2])"`` (zoo's way of writing keyword dicts) -> a dict of literals."""
    import ast

    m = re.fullmatch(r"\s*dict\((.*)\)\s*", text, re.S)
    try:
        if not m:
            raise ValueError
        call = ast.parse(f"f({m.group(1)})", mode="eval").body
        return {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
    except (ValueError, SyntaxError):
        raise policy_io.PolicyFileError(f"{where}: {text!r} is not 'dict(key=literal, ...)'"
                                        ) from None


def normalizes_obs(normalize, where: str) -> bool:
    """Whether a zoo/clutch-gym ``normalize`` value normalises observations."""
    if isinstance(normalize, str):
        normalize = parse_dict_string(normalize, where)
    if isinstance(normalize, dict):
        return bool(normalize.get("norm_obs", True))
    return bool(normalize)


@dataclass
class ModelFiles:
    """Where a model's files are and what its training said about the environment."""

    model: Path
    vecnormalize: Path | None = None
    env_kwargs: dict = field(default_factory=dict)
    #: whether training normalised observations (None: nothing says)
    normalize: bool | None = None
    #: the file that says so (config.yml, metadata.json)
    normalize_source: str | None = None
    algo: str | None = None   # from the layout (zoo's logs/<algo>/) or metadata
    env_wrapper: object = None
    layout: str = "file"


def _zoo_stats(run: Path, prefer: str | None = None) -> Path | None:
    """The stats folder of a zoo run folder (the one holding config.yml or args.yml)."""
    if prefer and (run / prefer).is_dir():
        return run / prefer
    found = sorted(d for d in run.iterdir() if d.is_dir() and (
        (d / "config.yml").is_file() or (d / "args.yml").is_file()
        or (d / "vecnormalize.pkl").is_file()))
    return found[0] if len(found) == 1 else None


def _zoo_run(path: Path, env: str | None) -> Path | None:
    """The latest zoo run folder under a log folder (``logs/`` or ``logs/<algo>/``)."""
    pattern = re.compile(r"(.+)_(\d+)$")
    runs = []
    for d in path.iterdir():
        m = pattern.fullmatch(d.name)
        if d.is_dir() and m and (env is None or m.group(1) == env) and (
                (d / f"{m.group(1)}.zip").is_file() or (d / "best_model.zip").is_file()):
            runs.append((m.group(1), int(m.group(2)), d))
    if not runs:
        return None
    if env is None and len({r[0] for r in runs}) > 1:
        raise policy_io.PolicyFileError(
            f"{path}: runs of several environments ({', '.join(sorted({r[0] for r in runs}))});"
            " name the run folder")
    return max(runs, key=lambda r: r[1])[2]


def locate(path: str | os.PathLike, env_id: str | None = None) -> ModelFiles:
    """Find the model zip, its VecNormalize file and its training's env keywords under
    ``path`` (see the module docstring); reads no pickle. ``env_id`` picks the run in a zoo
    log folder."""
    path = Path(path)
    if not path.exists():
        raise policy_io.PolicyFileError(f"model not found: {path}")
    env = env_name(env_id) if env_id else None
    algo = None
    if path.is_dir() and not (path / "model.zip").is_file() and not (
            path / "policy" / "model.zip").is_file() and not _zoo_model(path):
        for sub in [path] + [d for d in sorted(path.iterdir()) if d.is_dir()
                             and algo_name(d.name)]:
            run = _zoo_run(sub, env)
            if run is not None:
                path = run
                break
        else:
            raise policy_io.PolicyFileError(
                f"{path}: no model found (looked for model.zip, policy/model.zip, an rl_zoo3 "
                f"run <EnvName>_<n>/ with <EnvName>.zip or best_model.zip"
                f"{' for ' + env if env else ''})")
    if path.is_dir() and (path / "policy" / "model.zip").is_file():
        path = path / "policy"
    if path.is_dir() and (path / "model.zip").is_file():
        return _clutch_files(path / "model.zip")
    if path.is_dir():
        model = _zoo_model(path)
        run = path
    else:
        if path.suffix != ".zip":
            raise policy_io.PolicyFileError(f"{path}: not an SB3 model (.zip)")
        if (path.parent / "metadata.json").is_file() or (
                path.parent / "vecnormalize.pkl").is_file():
            return _clutch_files(path)
        model, run = path, path.parent
    files = ModelFiles(model, layout="zoo")
    stats = _zoo_stats(run, None if model.stem == "best_model" else model.stem)
    if algo_name(run.parent.name):
        algo = algo_name(run.parent.name)
    files.algo = algo
    if stats is None:
        files.layout = "file"
        return files
    if (stats / "vecnormalize.pkl").is_file():
        files.vecnormalize = stats / "vecnormalize.pkl"
    env_kwargs = {}
    if (stats / "config.yml").is_file():
        config = read_zoo_yaml(stats / "config.yml")
        if "normalize" in config:
            files.normalize = normalizes_obs(config["normalize"], str(stats / "config.yml"))
            files.normalize_source = str(stats / "config.yml")
        env_kwargs = config.get("env_kwargs") or {}
        if isinstance(env_kwargs, str):
            env_kwargs = parse_dict_string(env_kwargs, f"{stats / 'config.yml'}: env_kwargs")
        files.env_wrapper = config.get("env_wrapper")
    if (stats / "args.yml").is_file():
        args = read_zoo_yaml(stats / "args.yml")
        if isinstance(args.get("env_kwargs"), dict):   # the command line overrode the config
            env_kwargs = args["env_kwargs"]
        if files.algo is None and isinstance(args.get("algo"), str):
            files.algo = algo_name(args["algo"])
    files.env_kwargs = dict(env_kwargs)
    return files


def _zoo_model(run: Path) -> Path | None:
    for d in sorted(run.iterdir()):
        if d.is_dir() and (run / f"{d.name}.zip").is_file():
            return run / f"{d.name}.zip"
    zips = sorted(p for p in run.glob("*.zip") if p.name != "best_model.zip"
                  and not p.name.startswith("rl_model_"))
    if len(zips) == 1:
        return zips[0]
    if (run / "best_model.zip").is_file():
        return run / "best_model.zip"
    return None


def _clutch_files(model: Path) -> ModelFiles:
    folder = model.parent
    files = ModelFiles(model, layout="clutch-gym")
    if (folder / "vecnormalize.pkl").is_file():
        files.vecnormalize = folder / "vecnormalize.pkl"
    meta = folder / "metadata.json"
    if meta.is_file():
        data = json.loads(meta.read_text(encoding="utf-8"))
        config = data.get("config") or {}
        files.env_kwargs = dict(config.get("env_kwargs") or {})
        if "normalize" in config:
            files.normalize = normalizes_obs(config["normalize"], str(meta))
            files.normalize_source = str(meta)
        if isinstance(config.get("algo"), str):
            files.algo = algo_name(config["algo"])
    return files


def saved_algo(model: Path) -> str | None:
    """The algorithm a zip was saved by, read from its JSON ``data`` member (no unpickling),
    where the policy class's module names one; else None."""
    try:
        with zipfile.ZipFile(model) as zf:
            data = json.loads(zf.read("data"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile):
        return None
    module = (data.get("policy_class") or {}).get("__module__")
    return _POLICY_MODULES.get(module)


def observation_options(n_obs: int, metadata: dict, observe_temperature=None,
                        action_mode=None, where: str = "model") -> dict:
    """``observe_temperature`` and ``action_mode`` for a model with ``n_obs`` inputs: the
    explicit values, else the training metadata's, else (``observe_temperature``) inferred
    from ``n_obs``; a mismatch with the observation length is an error naming the source."""
    dims = OBS_DIMS
    if observe_temperature is not None:
        ot, source = bool(observe_temperature), "the observe_temperature option"
    elif "observe_temperature" in metadata:
        ot, source = bool(metadata["observe_temperature"]), "its env_kwargs"
    else:
        matches = [k for k, v in dims.items() if v == n_obs]
        if not matches:
            raise policy_io.PolicyFileError(
                f"{where}: observation has {n_obs} elements; clutch-gym observations have "
                f"{dims[False]} (default) or {dims[True]} (observe_temperature=True) -- not a "
                "model of these environments, or trained with an observation wrapper")
        ot, source = matches[0], None
    if source is not None and dims[ot] != n_obs:
        raise policy_io.PolicyFileError(
            f"{where}: observe_temperature={ot} (from {source}) means {dims[ot]} observation "
            f"elements, the model takes {n_obs}")
    mode = action_mode if action_mode is not None else metadata.get("action_mode", "torque")
    if mode not in ACTION_MODES:
        raise policy_io.PolicyFileError(f"{where}: action_mode {mode!r} is not one of "
                                        f"{', '.join(ACTION_MODES)}")
    return {"observe_temperature": ot, "action_mode": mode}


def load_model_agent(path: str | os.PathLike, algo: str | None = None, name: str | None = None,
                     trust_pickle: bool = False, observe_temperature: bool | None = None,
                     action_mode: str | None = None, env_id: str | None = None):
    """An :class:`~clutch_gym.training.agent.SB3Agent` for the SB3 / sb3-contrib model at
    ``path`` (any layout of :func:`locate`); ``algo`` None: from the zip or its layout, else
    PPO. Refuses without ``trust_pickle`` (the files are pickles) and warns with it; warns
    (:class:`MissingNormalizationWarning`) when training normalised observations and the
    statistics are absent."""
    from clutch_gym.training.agent import SB3Agent

    files = locate(path, env_id)
    where = str(files.model)
    found = saved_algo(files.model)
    if algo is not None:
        canonical = algo_name(algo)
        if canonical is None:
            raise policy_io.PolicyFileError(f"unknown algorithm {algo!r}; known: "
                                            f"{', '.join(ALGOS)}")
        if found is not None and found != canonical:
            raise policy_io.PolicyFileError(
                f"{where}: saved by {found.upper() if found != 'recurrentppo' else 'RecurrentPPO'}"
                f", not {canonical}; use {found}:{path}")
    else:
        canonical = found or files.algo or "ppo"
    cls = algo_class(canonical)
    if files.env_wrapper not in (None, [], {}):
        raise policy_io.PolicyFileError(
            f"{where}: trained with env_wrapper {files.env_wrapper!r}; the benchmark runs the "
            "plain environment, so the model would see other observations")
    model, vn = policy_io.load_sb3_pickle(files.model, files.vecnormalize,
                                          trust_pickle=trust_pickle, algo_class=cls)
    if vn is None and files.normalize:
        warnings.warn(
            f"{where}: trained with VecNormalize ({files.normalize_source} says normalize) but "
            f"no vecnormalize.pkl was found beside it; its observations run unnormalised and "
            "its results will not be its own", MissingNormalizationWarning, stacklevel=2)
    space = model.observation_space
    if len(space.shape) != 1:
        raise policy_io.PolicyFileError(f"{where}: observation space {space} is not flat")
    if tuple(model.action_space.shape) != (2,):
        raise policy_io.PolicyFileError(f"{where}: action space {model.action_space} is not the "
                                        "clutch envs' (2,)")
    options = observation_options(int(space.shape[0]), files.env_kwargs, observe_temperature,
                                  action_mode, where)
    if vn is not None and getattr(vn, "norm_obs", False) and \
            tuple(vn.obs_rms.mean.shape) != tuple(space.shape):
        raise policy_io.PolicyFileError(f"{files.vecnormalize}: statistics of shape "
                                        f"{vn.obs_rms.mean.shape}, the model takes {space.shape}")
    return SB3Agent.from_objects(model, vn, name=name or canonical, algo=canonical,
                                 recurrent=canonical in RECURRENT, files=files, **options)
