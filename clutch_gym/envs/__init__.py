"""Gymnasium environments of clutch-gym (see :mod:`clutch_gym.envs.clutch_env`)."""

from clutch_gym.envs.clutch_env import ClutchEnv
from clutch_gym.envs.core import RewardWeights
from clutch_gym.envs.vector_env import ClutchVectorEnv

__all__ = ["ClutchEnv", "ClutchVectorEnv", "RewardWeights"]
