"""rl_zoo3 ``--conf-file clutch_gym.training.hyperparams.sac``: the content of sac.yml."""

from clutch_gym.training.hyperparams import load

hyperparams = load("sac")
