# A tiny training config for the smoke tests (seconds, not minutes).
env_id: ClutchGym/Launch-v0
seed: 3
n_envs: 4
n_timesteps: 1024
policy: MlpPolicy
normalize: {norm_obs: true, norm_reward: true, clip_obs: 10.0, gamma: 0.99}
env_kwargs:
  action_mode: torque
  temperatures: {theta_cm_C: [80.0, 350.0], theta_a_C: [0.0, 80.0]}
hyperparams:
  n_steps: 128
  batch_size: 128
  n_epochs: 1
  learning_rate: lin_3e-4
  policy_kwargs: "dict(net_arch=[16, 16])"
eval:
  freq: 1024
  temperatures: ["80_80"]
checkpoint_freq: 512
torch_threads: 1
