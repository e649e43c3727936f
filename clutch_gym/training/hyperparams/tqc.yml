# rl_zoo3 hyperparameters (its format: the env id at the top, everything inline) of TQC (sb3-contrib) on the
# paper's manoeuvre: sb3-contrib's TQC defaults with the PPO config's env; untuned (no policy
# trained with it ships).
#
#   python -m rl_zoo3.train --algo tqc --env ClutchGym/LaunchUpshift-v0 \
#       --gym-packages clutch_gym --conf-file clutch_gym.training.hyperparams.tqc
#   clutch-gym train --config shipped:tqc --out runs/tqc     # the same file, native vector env
#
# rl_zoo3 steps n_envs single environments (DummyVecEnv); clutch-gym train steps the native
# batched vector env. "lin_<x>": linear schedule from x to 0 (both read it).
ClutchGym/LaunchUpshift-v0:
  n_envs: 8
  n_timesteps: !!float 1e7
  policy: MlpPolicy
  # zoo sets VecNormalize's gamma to the algorithm's
  normalize: "dict(norm_obs=True, norm_reward=True, clip_obs=10.0)"
  env_wrapper: null
  env_kwargs:
    action_mode: torque
    reward_weights:
      tracking_per_100rad_s: 2.0
      constraint_per_s: 5.0
      stall: 50.0
      slip_progress_per_rad_s: 0.05
      shift_progress: 20.0
    temperatures:
      theta_cm_C: [80.0, 350.0]
      theta_a_C: [0.0, 80.0]
    vehicle_randomization:
      mass_kg: [1150.0, 1500.0]
      road_grade_rad: [-0.03, 0.03]
      friction_scale: [0.9, 1.1]
  learning_rate: !!float 3e-4
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 10000
  gamma: 0.995
  tau: 0.005
  train_freq: 1
  gradient_steps: 8
  ent_coef: auto
  policy_kwargs: "dict(net_arch=[256, 256], n_critics=2, n_quantiles=25)"
  top_quantiles_to_drop_per_net: 2
