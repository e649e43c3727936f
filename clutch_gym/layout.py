"""Index constants of the packed parameter vector (see :func:`clutch_gym.params.pack`).

Generated from the dataclass field order in ``params.py`` so there is one source of truth:
``layout.FRICTION_NOMINAL`` is the index of ``friction.nominal``. The compiled physics reads
these as compile-time constants.
"""

from clutch_gym.params import LAYOUT, PACKED_SIZE  # noqa: F401

for _name, (_start, _length) in LAYOUT.items():
    globals()[_name] = _start
del _name, _start, _length
