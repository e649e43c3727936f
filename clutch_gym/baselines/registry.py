"""Factories of the non-learned controllers by benchmark name.

``CONTROLLERS[name](params)`` builds the controller for the vehicle ``params`` (a
:class:`~clutch_gym.params.ClutchParams`, a TOML path or None for the defaults), as
``SwitchedMPC(params)`` does. ``clutch_gym.eval.benchmark.make_controller`` can look names up here.
"""

from __future__ import annotations

from collections.abc import Callable

from clutch_gym.baselines.mpc import SwitchedMPC
from clutch_gym.baselines.mpc_offset_free import AdaptiveMPC, OffsetFreeMPC
from clutch_gym.baselines.pi import PISlipController

CONTROLLERS: dict[str, Callable] = {
    "mpc_paper": SwitchedMPC,
    "mpc_thermal": lambda params=None: SwitchedMPC(params, thermal_tcu=True),
    "mpc_offset_free": OffsetFreeMPC,
    "mpc_adaptive": AdaptiveMPC,
    "pi": PISlipController,
}


def make(name: str, params=None):
    """The controller ``name`` of :data:`CONTROLLERS` for ``params``."""
    try:
        factory = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}") \
            from None
    return factory(params)


__all__ = ["CONTROLLERS", "make"]
