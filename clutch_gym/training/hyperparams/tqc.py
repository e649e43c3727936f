"""rl_zoo3 ``--conf-file clutch_gym.training.hyperparams.tqc``: the content of tqc.yml."""

from clutch_gym.training.hyperparams import load

hyperparams = load("tqc")
