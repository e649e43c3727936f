"""Policy files that cannot execute code: safetensors weights, a JSON spec, a SHA-256 manifest.

A stable-baselines3 ``model.zip`` is read through cloudpickle and a ``vecnormalize.pkl``
through pickle: opening either runs whatever code the file carries. clutch-gym therefore
ships, trains into and loads a policy folder that holds only data:

============================  ==============================================================
``policy.safetensors``        the network's tensors, plus the observation normalisation
                              arrays (``normalization.*``) -- safetensors has no code path
``policy.json``               format, algorithm, architecture (activation, net_arch, ... from
                              an allow-list of names, never an import path), spaces,
                              normalisation scalars, the env keywords the policy expects
``manifest.json``             SHA-256 and size of every file of the folder, checked on load
``metadata.json``, ...        provenance (listed in the manifest, so also checked)
============================  ==============================================================

A folder is written to a temporary name and swapped into place as a whole
(:func:`clutch_gym.files.replace_dir`), so a kill leaves the previous policy or the new one.
Reading an SB3 pickle stays possible with ``trust_pickle=True`` (CLI ``--trust-pickle``) and a
warning; :func:`convert_sb3` turns such files into a safe folder once.
"""

from __future__ import annotations

import json
import os
import sys
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from clutch_gym.files import atomic_write_json, replace_dir, sha256_file, temporary_dir

FORMAT = "clutch-gym-policy/1"
#: policies installed with the package, loadable as ``shipped:<name>``
SHIPPED_DIR = Path(__file__).resolve().parents[1] / "policies"
SHIPPED_PREFIX = "shipped:"
MANIFEST = "manifest.json"
SPEC = "policy.json"
WEIGHTS = "policy.safetensors"
PICKLE_FILES = ("model.zip", "vecnormalize.pkl")

PICKLE_RISK = ("SB3 model.zip and vecnormalize.pkl files are read with (cloud)pickle, which "
               "executes any code the file carries; load them only from a source you trust")


#: SB3 zip entries replaced at load (not unpickled): training schedules, unused when acting
INFERENCE_CUSTOM_OBJECTS = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0,
                            "clip_range": lambda _: 0.0, "clip_range_vf": None,
                            "exploration_schedule": lambda _: 0.0}


class PolicyFileError(ValueError):
    """A policy folder is missing, incomplete, tampered with or of an unknown format; the
    message names the folder and the file."""


class UnsafePolicyError(PolicyFileError):
    """Loading would read a pickle and ``trust_pickle`` was not given."""


def _activations():
    import torch.nn as nn

    return {name: getattr(nn, name) for name in
            ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Sigmoid", "Softplus")}


def _features_extractors():
    from stable_baselines3.common.torch_layers import FlattenExtractor

    return {"FlattenExtractor": FlattenExtractor}


def _optimizers():
    import torch.optim as optim

    return {name: getattr(optim, name) for name in ("Adam", "AdamW", "RMSprop", "SGD")}


def _name_of(value, allowed: dict, what: str) -> str:
    for name, cls in allowed.items():
        if value is cls:
            return name
    raise PolicyFileError(f"{what} {value!r} is not one the safe policy format can name "
                          f"({sorted(allowed)})")


def _class_of(name: str, allowed: dict, what: str, where: Path):
    if name not in allowed:
        raise PolicyFileError(f"{where}: {what} {name!r} is not allowed ({sorted(allowed)})")
    return allowed[name]


@dataclass
class Normalization:
    """VecNormalize statistics, frozen (observation) and for fine-tuning (return)."""

    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    ret_mean: float
    ret_var: float
    ret_count: float
    clip_obs: float
    clip_reward: float
    gamma: float
    epsilon: float
    norm_obs: bool
    norm_reward: bool

    @classmethod
    def from_vecnormalize(cls, vn) -> Normalization:
        return cls(np.asarray(vn.obs_rms.mean, np.float64), np.asarray(vn.obs_rms.var, np.float64),
                   float(vn.obs_rms.count), float(np.asarray(vn.ret_rms.mean)),
                   float(np.asarray(vn.ret_rms.var)), float(vn.ret_rms.count),
                   float(vn.clip_obs), float(vn.clip_reward), float(vn.gamma), float(vn.epsilon),
                   bool(vn.norm_obs), bool(vn.norm_reward))

    def apply_to(self, vn) -> None:
        """Copy these statistics into a live VecNormalize (``vn.training`` is left as is)."""
        if vn.obs_rms.mean.shape != self.obs_mean.shape:
            raise PolicyFileError(f"normalisation statistics have shape {self.obs_mean.shape}, "
                                  f"the environment's observation {vn.obs_rms.mean.shape}")
        vn.obs_rms.mean = self.obs_mean.copy()
        vn.obs_rms.var = self.obs_var.copy()
        vn.obs_rms.count = self.obs_count
        vn.ret_rms.mean = np.float64(self.ret_mean)
        vn.ret_rms.var = np.float64(self.ret_var)
        vn.ret_rms.count = self.ret_count
        vn.clip_obs, vn.clip_reward = self.clip_obs, self.clip_reward
        vn.gamma, vn.epsilon = self.gamma, self.epsilon
        vn.norm_obs, vn.norm_reward = self.norm_obs, self.norm_reward

    def scalars(self) -> dict:
        d = asdict(self)
        d.pop("obs_mean")
        d.pop("obs_var")
        return d


@dataclass
class LoadedPolicy:
    """What :func:`load_policy` returns: an SB3 ``ActorCriticPolicy`` in eval mode, its
    normalisation (or None) and the spec."""

    policy: object
    normalization: Normalization | None
    spec: dict
    folder: Path


def _box_spec(box) -> dict:
    return {"shape": list(box.shape), "dtype": str(box.dtype)}


def _box_tensors(prefix: str, box) -> dict:
    return {f"{prefix}.low": np.asarray(box.low, np.float32),
            f"{prefix}.high": np.asarray(box.high, np.float32)}


def _box_from(spec: dict, tensors: dict, prefix: str):
    from gymnasium import spaces

    shape = tuple(spec["shape"])
    low = tensors.get(f"{prefix}.low")
    high = tensors.get(f"{prefix}.high")
    low = np.full(shape, -np.inf, np.float32) if low is None else np.asarray(low)
    high = np.full(shape, np.inf, np.float32) if high is None else np.asarray(high)
    return spaces.Box(low.reshape(shape), high.reshape(shape), dtype=np.dtype(spec["dtype"]))


def policy_spec(policy, normalization: Normalization | None = None,
                env_kwargs: dict | None = None) -> tuple[dict, dict]:
    """The JSON spec and the tensor dict that describe ``policy`` (an ActorCriticPolicy)."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    if type(policy) is not ActorCriticPolicy:
        raise PolicyFileError(f"only SB3 ActorCriticPolicy (MlpPolicy) is supported, got "
                              f"{type(policy).__name__}")
    params = policy._get_constructor_parameters()
    if params.get("use_sde"):
        raise PolicyFileError("policies with gSDE (use_sde=True) are not supported")
    net_arch = params["net_arch"]
    kwargs = {
        "net_arch": net_arch,
        "activation_fn": _name_of(params["activation_fn"], _activations(), "activation_fn"),
        "ortho_init": bool(params["ortho_init"]),
        "log_std_init": float(params["log_std_init"]),
        "share_features_extractor": bool(getattr(policy, "share_features_extractor", True)),
        "features_extractor_class": _name_of(params["features_extractor_class"],
                                             _features_extractors(), "features_extractor"),
        "normalize_images": bool(params["normalize_images"]),
        "optimizer_class": _name_of(params["optimizer_class"], _optimizers(), "optimizer"),
        "optimizer_kwargs": dict(params.get("optimizer_kwargs") or {}),
    }
    if params.get("features_extractor_kwargs"):
        raise PolicyFileError("features_extractor_kwargs are not supported by the safe format")
    tensors = {f"policy.{k}": v.detach().cpu().contiguous()
               for k, v in policy.state_dict().items()}
    tensors.update({k: _tensor(v) for k, v in _box_tensors("observation_space",
                                                           policy.observation_space).items()})
    tensors.update({k: _tensor(v) for k, v in _box_tensors("action_space",
                                                           policy.action_space).items()})
    spec = {
        "format": FORMAT,
        "algorithm": "PPO",
        "policy_class": "ActorCriticPolicy",
        "policy_kwargs": kwargs,
        "observation_space": _box_spec(policy.observation_space),
        "action_space": _box_spec(policy.action_space),
        "normalization": None,
        "env_kwargs": _jsonable(env_kwargs or {}),
    }
    if normalization is not None:
        spec["normalization"] = normalization.scalars()
        tensors["normalization.obs_mean"] = _tensor(normalization.obs_mean)
        tensors["normalization.obs_var"] = _tensor(normalization.obs_var)
    return spec, tensors


def _tensor(array):
    import torch

    return torch.from_numpy(np.ascontiguousarray(array)).clone()


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def write_manifest(folder: Path) -> dict:
    """Hash every regular file of ``folder`` (except the manifest) into ``manifest.json``."""
    files = {}
    for path in sorted(folder.iterdir()):
        if path.name == MANIFEST or not path.is_file() or path.is_symlink():
            continue
        files[path.name] = {"sha256": sha256_file(path), "bytes": path.stat().st_size}
    manifest = {"format": FORMAT, "files": files}
    atomic_write_json(folder / MANIFEST, manifest)
    return manifest


def verify_manifest(folder: str | os.PathLike, required=(SPEC, WEIGHTS)) -> dict:
    """Check every file the manifest lists against its SHA-256; raise naming the file."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise PolicyFileError(f"{folder}: no {MANIFEST}; not a clutch-gym policy folder")
    try:
        manifest = json.loads(path.read_text(encoding="utf-8"))
        files = manifest["files"]
        fmt = manifest["format"]
    except (ValueError, KeyError, TypeError):
        raise PolicyFileError(f"{path}: not a valid manifest (JSON with 'format', 'files')"
                              ) from None
    if fmt != FORMAT:
        raise PolicyFileError(f"{path}: format {fmt!r}, expected {FORMAT!r}")
    for name in required:
        if name not in files:
            raise PolicyFileError(f"{path}: does not list {name}")
    for name, entry in files.items():
        target = folder / name
        if Path(name).name != name or target.is_symlink() or not target.is_file():
            raise PolicyFileError(f"{folder}: {name} listed in the manifest is missing (or not a "
                                  "plain file in the folder)")
        if sha256_file(target) != entry.get("sha256"):
            raise PolicyFileError(f"{target}: SHA-256 does not match the manifest; the file was "
                                  "changed or is incomplete")
    return manifest


def write_policy_files(folder: Path, policy, normalization: Normalization | None = None,
                       env_kwargs: dict | None = None) -> None:
    """Write ``policy.json`` and ``policy.safetensors`` into an existing folder (no manifest)."""
    from safetensors.torch import save_file

    spec, tensors = policy_spec(policy, normalization, env_kwargs)
    save_file(tensors, str(folder / WEIGHTS), metadata={"format": FORMAT})
    atomic_write_json(folder / SPEC, spec)


def save_policy(folder: str | os.PathLike, policy, normalization: Normalization | None = None,
                env_kwargs: dict | None = None, extra_json: dict | None = None,
                extra_files: dict | None = None) -> Path:
    """Write a complete policy folder at ``folder`` atomically (temp folder, then swap).

    ``extra_json``: {file name: JSON-able} written beside (metadata.json, evaluations.json);
    ``extra_files``: {file name: path} copied in. All are covered by the manifest.
    """
    import shutil

    folder = Path(folder)
    tmp = temporary_dir(folder)
    try:
        write_policy_files(tmp, policy, normalization, env_kwargs)
        for name, data in (extra_json or {}).items():
            atomic_write_json(tmp / name, data, default=float)
        for name, src in (extra_files or {}).items():
            shutil.copyfile(src, tmp / name)
        write_manifest(tmp)
        replace_dir(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def read_policy_files(folder: Path) -> tuple[dict, dict]:
    """Spec and tensors of a verified folder (call :func:`verify_manifest` first)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    try:
        spec = json.loads((folder / SPEC).read_text(encoding="utf-8"))
    except ValueError as exc:
        raise PolicyFileError(f"{folder / SPEC}: not valid JSON ({exc.__class__.__name__})"
                              ) from None
    if spec.get("format") != FORMAT:
        raise PolicyFileError(f"{folder / SPEC}: format {spec.get('format')!r}, expected "
                              f"{FORMAT!r}")
    try:
        tensors = load_file(str(folder / WEIGHTS), device="cpu")
    except (SafetensorError, OSError, ValueError) as exc:
        raise PolicyFileError(f"{folder / WEIGHTS}: not a readable safetensors file "
                              f"({exc.__class__.__name__})") from None
    return spec, tensors


def build_policy(spec: dict, tensors: dict, where: Path):
    """An ActorCriticPolicy from a spec and its tensors (weights loaded, strict)."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    if spec.get("algorithm") != "PPO" or spec.get("policy_class") != "ActorCriticPolicy":
        raise PolicyFileError(f"{where}: algorithm/policy_class {spec.get('algorithm')!r}/"
                              f"{spec.get('policy_class')!r} not supported")
    kw = dict(spec["policy_kwargs"])
    kw["activation_fn"] = _class_of(kw["activation_fn"], _activations(), "activation_fn", where)
    kw["features_extractor_class"] = _class_of(kw["features_extractor_class"],
                                               _features_extractors(), "features_extractor",
                                               where)
    kw["optimizer_class"] = _class_of(kw["optimizer_class"], _optimizers(), "optimizer", where)
    arrays = {k: v.numpy() for k, v in tensors.items() if not k.startswith("policy.")}
    obs_space = _box_from(spec["observation_space"], arrays, "observation_space")
    act_space = _box_from(spec["action_space"], arrays, "action_space")
    policy = ActorCriticPolicy(obs_space, act_space, lambda _: 0.0, **kw)
    state = {k[len("policy."):]: v for k, v in tensors.items() if k.startswith("policy.")}
    try:
        policy.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise PolicyFileError(f"{where}: weights do not fit the architecture: "
                              f"{str(exc).splitlines()[0]}") from None
    policy.set_training_mode(False)
    return policy


def normalization_from(spec: dict, tensors: dict) -> Normalization | None:
    scalars = spec.get("normalization")
    if scalars is None:
        return None
    return Normalization(obs_mean=tensors["normalization.obs_mean"].numpy().astype(np.float64),
                         obs_var=tensors["normalization.obs_var"].numpy().astype(np.float64),
                         **scalars)


def shipped_policies() -> list[str]:
    return sorted(p.name for p in SHIPPED_DIR.iterdir() if (p / MANIFEST).is_file())


def resolve(path: str | os.PathLike) -> Path:
    """``shipped:<name>`` -> the installed policy folder; anything else as a path."""
    text = os.fspath(path)
    if not text.startswith(SHIPPED_PREFIX):
        return Path(path)
    name = text[len(SHIPPED_PREFIX):]
    if name not in shipped_policies():
        raise PolicyFileError(f"{text}: no shipped policy of that name; shipped: "
                              f"{', '.join(shipped_policies())}")
    return SHIPPED_DIR / name


def policy_folder(path: str | os.PathLike) -> Path:
    """The policy folder of ``path``: a policy folder itself, a training run's ``policy/``,
    or ``shipped:<name>``."""
    path = resolve(path)
    if (path / MANIFEST).is_file():
        return path
    if (path / "policy" / MANIFEST).is_file():
        return path / "policy"
    return path


def load_policy(path: str | os.PathLike) -> LoadedPolicy:
    """Verify and load a safe policy folder (or a training run's ``policy/`` inside it)."""
    folder = policy_folder(path)
    if not folder.exists():
        raise PolicyFileError(f"policy folder not found: {folder}")
    pickled = folder.is_file() and folder.suffix in (".zip", ".pkl")
    if pickled or (not (folder / MANIFEST).is_file()
                   and any((folder / n).exists() for n in PICKLE_FILES)):
        raise UnsafePolicyError(f"{folder} holds only an SB3 pickle ({', '.join(PICKLE_FILES)}). "
                                f"{PICKLE_RISK}. Pass trust_pickle=True (CLI --trust-pickle) to "
                                "load it anyway, or convert it once with "
                                "`clutch-gym convert-policy --trust-pickle`.")
    verify_manifest(folder)
    spec, tensors = read_policy_files(folder)
    policy = build_policy(spec, tensors, folder)
    return LoadedPolicy(policy, normalization_from(spec, tensors), spec, folder)


def load_sb3_pickle(model_path: str | os.PathLike, vecnormalize_path=None, *,
                    trust_pickle: bool = False, algo_class=None):
    """(model, VecNormalize or None) from SB3's own pickle-based files, only when trusted.
    ``algo_class``: the SB3 / sb3-contrib class to load with (default PPO)."""
    if not trust_pickle:
        raise UnsafePolicyError(f"{model_path}: {PICKLE_RISK}. Pass trust_pickle=True "
                                "(CLI --trust-pickle) to load it anyway.")
    warnings.warn(f"loading {model_path}"
                  f"{' and ' + str(vecnormalize_path) if vecnormalize_path else ''} with "
                  f"trust_pickle=True: {PICKLE_RISK}", stacklevel=2)
    import pickle

    if algo_class is None:
        from stable_baselines3 import PPO as algo_class

    model_path = Path(model_path)
    if not model_path.is_file():
        raise PolicyFileError(f"{algo_class.__name__} model not found: {model_path}")
    try:
        # the schedules are closures pickled by the training code (rl_zoo3's linear_schedule
        # imports rl_zoo3, whose import patches gymnasium's TimeLimit process-wide); acting
        # needs none of them, so they are not unpickled at all
        model = algo_class.load(str(model_path), device="cpu",
                                custom_objects=INFERENCE_CUSTOM_OBJECTS)
    except (KeyError, TypeError, ValueError, AttributeError, RuntimeError) as exc:
        raise PolicyFileError(f"{model_path}: cannot be read as a {algo_class.__name__} model "
                              f"({exc.__class__.__name__}: {(str(exc).splitlines() or [''])[0]})"
                              ) from None
    vn = None
    if vecnormalize_path is not None:
        with open(vecnormalize_path, "rb") as fh:
            vn = pickle.load(fh)
    return model, vn


def convert_sb3(src: str | os.PathLike, dst: str | os.PathLike, *, trust_pickle: bool = False,
                vecnormalize_path=None) -> Path:
    """Turn an SB3 ``model.zip`` (+ ``vecnormalize.pkl``, ``metadata.json``,
    ``evaluations.json`` when beside it) into a safe policy folder at ``dst``."""
    src = Path(src)
    folder = src if src.is_dir() else src.parent
    model_path = src / "model.zip" if src.is_dir() else src
    if vecnormalize_path is None and (folder / "vecnormalize.pkl").is_file():
        vecnormalize_path = folder / "vecnormalize.pkl"
    model, vn = load_sb3_pickle(model_path, vecnormalize_path, trust_pickle=trust_pickle)
    extra = {}
    env_kwargs = {}
    for name in ("metadata.json", "evaluations.json"):
        if (folder / name).is_file():
            extra[name] = json.loads((folder / name).read_text(encoding="utf-8"))
    if "metadata.json" in extra:
        env_kwargs = (extra["metadata.json"].get("config") or {}).get("env_kwargs") or {}
    norm = Normalization.from_vecnormalize(vn) if vn is not None else None
    return save_policy(dst, model.policy, norm, env_kwargs, extra_json=extra)


def main(argv=None) -> int:
    """``clutch-gym convert-policy SRC --out DST --trust-pickle``"""

    from clutch_gym.cli import Parser  # one-line usage errors, exit 2

    parser = Parser(
        prog="clutch-gym convert-policy",
        description="Convert an SB3 model.zip (+ vecnormalize.pkl) into a safe policy folder.")
    parser.add_argument("src", help="SB3 model.zip, or a folder holding model.zip")
    parser.add_argument("--out", required=True, help="policy folder to write")
    parser.add_argument("--vecnormalize", help="vecnormalize.pkl (default: beside the model)")
    parser.add_argument("--trust-pickle", action="store_true",
                        help=f"required: {PICKLE_RISK}")
    args = parser.parse_args(argv)
    try:
        out = convert_sb3(args.src, args.out, trust_pickle=args.trust_pickle,
                          vecnormalize_path=args.vecnormalize)
    except PolicyFileError as exc:
        print(f"clutch-gym convert-policy: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({', '.join(sorted(verify_manifest(out)['files']))})")
    return 0
