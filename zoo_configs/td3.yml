# TD3 baseline for the UGV path-tracking envs, in RL Zoo's format (`dvmpc-zoo train --algo td3`).
#
# Where the values come from: RL Zoo's tuned TD3 entries for Pendulum-v1 and LunarLanderContinuous-v3 (gamma 0.98,
# learning rate 1e-3, Gaussian action noise of std 0.1, train_freq = gradient_steps = 1, net_arch [400, 300]), with
# the budget cut to these short tasks: an episode is 250 steps, 50k steps are 200 episodes, the buffer keeps all of
# them and learning starts after 1000 steps (4 episodes) instead of 10000.

# The module whose import registers the env ids below; dvmpc-zoo imports it (RL Zoo ignores this key).
gym_packages: [ugv_envs, cartpole_envs]

UGV/PathTracking-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.98
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"

# Sparse reward: the same settings, so that only the reward differs.
UGV/PathTrackingSparse-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.98
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"

# Cart-pole swing-up (cartpole_envs): the same settings with gamma 0.99 (the UGV's 0.98 per 0.1 s at dt = 0.05 s);
# 50k steps are 250 episodes of 200 steps.
CartPole/SwingUp-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"

# Sparse swing-up reward: the same settings, so that only the reward differs.
CartPole/SwingUpSparse-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  gamma: 0.99
  train_freq: 1
  gradient_steps: 1
  noise_type: normal
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300])"
