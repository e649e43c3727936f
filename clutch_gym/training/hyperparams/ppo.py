"""rl_zoo3 ``--conf-file clutch_gym.training.hyperparams.ppo``: the content of ppo.yml."""

from clutch_gym.training.hyperparams import load

hyperparams = load("ppo")
