# PPO on the paper's manoeuvre (launch + 1st->2nd upshift at 6 s) on the VEHICLE-fidelity
# plant (driveline compliance, engine delay/lag/idle governor, actuator dead time/play/rate
# limit, facings heated by slip power) with randomised temperatures, mass, grade and friction.
# Same reward and hyperparameters as ppo_launch_upshift.yaml, so the two policies differ only
# in the plant they were trained on, and starts from the shipped paper-fidelity policy
# (init_from: its weights and normalisation; trained from scratch for 21M steps the policy
# launched but never learned to open the clutch for the synchroniser in neutral).
# rl-baselines3-zoo style: `hyperparams` go to stable_baselines3.PPO;
# "lin_<x>" is a linear schedule from x to 0; policy_kwargs is a dict or a "dict(...)" string.
env_id: ClutchGym/LaunchUpshift-v0
seed: 5
n_envs: 64
n_timesteps: 10000000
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
  # the env's reward plus shaping: the MPC's tracking objective, potential-based slip and
  # shift progress, a firmer constraint cost and a stall penalty larger than what an early
  # stall saves. Evidence (runs of 2-12M steps): without tracking and with exploration std
  # 0.37 no engagement; with stall 20 some seeds learn to stall at once; with stall 100 none
  # engage; without shift progress (or with 5) the policy never takes the gear out.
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
    friction_scale: [0.85, 1.15]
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
