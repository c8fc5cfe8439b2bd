# PPO baseline for the UGV path-tracking envs, in RL Zoo's format (`dvmpc-zoo train --algo ppo`).
#
# Where the values come from: RL Zoo's tuned PPO entry for Pendulum-v1 (4 envs, n_steps 1024, gae_lambda 0.95,
# 10 epochs, learning rate 1e-3, clip 0.2, gSDE with sde_sample_freq 4), and its use of `normalize` for the
# continuous-control tasks (BipedalWalker-v3, the PyBullet tasks). gamma is 0.98 as for the other algorithms here, so
# the returns compare. PPO is on-policy, so it gets 4x the off-policy budget: 200k steps are 800 episodes of 250.

# The module whose import registers the env ids below; dvmpc-zoo imports it (RL Zoo ignores this key).
gym_packages: [ugv_envs, cartpole_envs]

UGV/PathTracking-v0:
  normalize: true
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  n_steps: 1024
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.98
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: 1.0e-3
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 4

# Sparse reward: the same settings, so that only the reward differs.
UGV/PathTrackingSparse-v0:
  normalize: true
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  n_steps: 1024
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.98
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: 1.0e-3
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 4

# Cart-pole swing-up (cartpole_envs): the same settings with gamma 0.99 (the UGV's 0.98 per 0.1 s at dt = 0.05 s);
# 200k steps are 1000 episodes of 200 steps.
CartPole/SwingUp-v0:
  normalize: true
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  n_steps: 1024
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.99
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: 1.0e-3
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 4

# Sparse swing-up reward: the same settings, so that only the reward differs.
CartPole/SwingUpSparse-v0:
  normalize: true
  n_envs: 4
  n_timesteps: 200000
  policy: MlpPolicy
  n_steps: 1024
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.99
  n_epochs: 10
  ent_coef: 0.0
  learning_rate: 1.0e-3
  clip_range: 0.2
  use_sde: true
  sde_sample_freq: 4
