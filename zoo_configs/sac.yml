# SAC baseline for the package's envs (the UGV, the cart-pole, DeepMind Control's cart-pole), in RL Zoo's format
# (keyed by env id; `dvmpc-zoo train --algo sac`).
#
# Where the values come from: RL Zoo's tuned SAC entries for smooth continuous-control tasks with a 2-d action
# (LunarLanderContinuous-v3: learning rate 7.3e-4, batch 256, ent_coef auto, tau 0.01; BipedalWalker-v3 and the
# PyBullet tasks: gamma 0.98, tau 0.02, train_freq = gradient_steps = 8), with the budget cut to these short tasks.
# An episode is 250 steps (25 s at dt = 0.1 s), so 50k steps are 200 episodes; the buffer keeps all of them.
# gamma 0.98 (a 5 s horizon) is also DVMPC's value, so the returns compare.

# The module whose import registers the env ids below; dvmpc-zoo imports it (RL Zoo ignores this key).
gym_packages: [ugv_envs, cartpole_envs, dmc_envs]

UGV/PathTracking-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 7.3e-4
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  ent_coef: auto
  gamma: 0.98
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  policy_kwargs: "dict(net_arch=[256, 256])"

# Sparse reward (-0.5 outside the 0.1 m box): the same settings, so that only the reward differs.
UGV/PathTrackingSparse-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 7.3e-4
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  ent_coef: auto
  gamma: 0.98
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  policy_kwargs: "dict(net_arch=[256, 256])"

# Cart-pole swing-up (cartpole_envs): the same settings with gamma 0.99, the UGV's 0.98 per 0.1 s at dt = 0.05 s. An
# episode is 200 steps (10 s), so 50k steps are 250 episodes.
CartPole/SwingUp-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 7.3e-4
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  ent_coef: auto
  gamma: 0.99
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  policy_kwargs: "dict(net_arch=[256, 256])"

# Sparse swing-up reward: the same settings, so that only the reward differs.
CartPole/SwingUpSparse-v0:
  n_timesteps: 50000
  policy: MlpPolicy
  learning_rate: 7.3e-4
  buffer_size: 50000
  batch_size: 256
  learning_starts: 1000
  ent_coef: auto
  gamma: 0.99
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  policy_kwargs: "dict(net_arch=[256, 256])"

# DeepMind Control's MuJoCo cart-pole (dmc_envs): the cart-pole entries' settings, at TD-MPC's budget of 100k DMC steps
# (action repeat 5: 20k env steps of 0.05 s, so gamma 0.99 as on the package's cart-pole). An episode is 200 env
# steps, so 20k steps are 100 episodes; the buffer keeps all of them.
DMC/CartPoleSwingUp-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  learning_rate: 7.3e-4
  buffer_size: 20000
  batch_size: 256
  learning_starts: 1000
  ent_coef: auto
  gamma: 0.99
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  policy_kwargs: "dict(net_arch=[256, 256])"

# Sparse DMC reward: the same settings, so that only the reward differs.
DMC/CartPoleSwingUpSparse-v0:
  n_timesteps: 20000
  policy: MlpPolicy
  learning_rate: 7.3e-4
  buffer_size: 20000
  batch_size: 256
  learning_starts: 1000
  ent_coef: auto
  gamma: 0.99
  tau: 0.02
  train_freq: 8
  gradient_steps: 8
  policy_kwargs: "dict(net_arch=[256, 256])"
