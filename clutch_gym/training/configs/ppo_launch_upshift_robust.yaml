# PPO on the paper's manoeuvre (launch + 1st->2nd upshift at 6 s) on the VEHICLE-fidelity
# plant with domain randomisation over the robustness matrix's ranges (issue 13), a little
# wider: mass, uphill grade, friction scale, actuator dead time, engine torque-rise lag and
# speed-sensor noise drawn per episode (clutch_gym.scenarios.VehicleRandomization), facing
# temperature 80-350 C. Same reward and hyperparameters as ppo_launch_upshift_vehicle.yaml.
# init_from: the shipped PAPER-fidelity policy, chosen by a pilot: deterministic on 64
# episodes of this randomisation, ppo_launch_upshift succeeded in 72 % (25 % stalled),
# ppo_launch_upshift_vehicle in 17 % (81 % stalled; 97 % with dead time > 25 ms); 262k steps
# of this config from the paper policy already gave 83 %. The shipped
# policies/ppo_launch_upshift_robust is this run's final policy (12M steps, 603 s on the
# 2 shared cores, env stepping 37 % of wall): 94 % success, no stall on 256 held-out
# episodes of this randomisation (a 3.6M-step run: 90 %, 6 % stalled). It launches at
# 350 C but rarely completes the upshift there (the facings fade past 360 C with the
# clutch fully closed); 4M more steps at theta_cm 230-350 C and lin_1e-4 did not fix
# that and gave 92 % / 2 % stalled, so they were not kept.
# rl-baselines3-zoo style: `hyperparams` go to stable_baselines3.PPO;
# "lin_<x>" is a linear schedule from x to 0; policy_kwargs is a dict or a "dict(...)" string.
env_id: ClutchGym/LaunchUpshift-v0
seed: 7
n_envs: 64
n_timesteps: 12000000
init_from: shipped:ppo_launch_upshift
policy: MlpPolicy
normalize:
  norm_obs: true
  norm_reward: true
  clip_obs: 10.0
  gamma: 0.995
env_kwargs:
  fidelity: vehicle
  action_mode: torque
  # the reward shaping of ppo_launch_upshift_vehicle.yaml (see the evidence there)
  reward_weights:
    tracking_per_100rad_s: 2.0
    constraint_per_s: 5.0
    stall: 50.0
    slip_progress_per_rad_s: 0.05
    shift_progress: 20.0
  temperatures:
    theta_cm_C: [80.0, 350.0]
    theta_a_C: [0.0, 80.0]
  # robustness matrix "full": mass 1040-1560 kg, grade 0-8 % (0.080 rad), friction
  # 0.85-1.15, noise 0-1 rad/s, dead time 0-40 ms, torque-rise lag 50-300 ms
  vehicle_randomization:
    mass_kg: [1000.0, 1600.0]
    road_grade_rad: [-0.02, 0.085]
    friction_scale: [0.82, 1.18]
    actuator_dead_time_s: [0.0, 0.045]
    engine_torque_lag_rise_s: [0.04, 0.32]
    sensor_noise_rad_s: [0.0, 1.1]
hyperparams:
  n_steps: 128
  batch_size: 2048
  n_epochs: 5
  learning_rate: lin_3e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.001
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=[64, 64], log_std_init=-1.5)"
eval:
  freq: 1000000
  temperatures: ["80_80", "144_110", "275_213", "350_250"]
checkpoint_freq: 1000000
torch_threads: 1
