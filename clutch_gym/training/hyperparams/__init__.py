"""rl_zoo3 hyperparameter files (``ppo.yml``, ``sac.yml``, ``tqc.yml``) shipped with clutch-gym.

rl_zoo3 reads them as a file (``--conf-file PATH``) or, from any installation, as a module
whose ``hyperparams`` is the file's content (``--conf-file
clutch_gym.training.hyperparams.ppo``); ``clutch-gym train --config shipped:ppo`` reads the
same file. :func:`path` gives a file's location.
"""

from __future__ import annotations

from pathlib import Path

DIR = Path(__file__).resolve().parent


def path(algo: str) -> Path:
    """The shipped rl_zoo3 hyperparameter file of ``algo`` (ppo, sac, tqc)."""
    p = DIR / f"{algo}.yml"
    if not p.is_file():
        raise FileNotFoundError(f"no shipped rl_zoo3 hyperparameters for {algo!r}; shipped: "
                                f"{', '.join(names())}")
    return p


def names() -> list[str]:
    return sorted(p.stem for p in DIR.glob("*.yml"))


def load(algo: str) -> dict:
    """The file's content (``{env id: hyperparameters}``), read with yaml.safe_load."""
    import yaml

    return yaml.safe_load(path(algo).read_text(encoding="utf-8"))
