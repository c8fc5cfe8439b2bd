# DVMPC (Deep Value MPC, Karnchanachari et al., L4DC 2020) in RL Zoo's format: `dvmpc-zoo train --algo dvmpc --env ID`.
#
# Every hyperparameter of the paper's Algorithm 1 is written out, even where it equals DVMPC's default, so that this
# file is the record of a run (RL Zoo copies the entry to logs/dvmpc/<env>_<k>/<env>/config.yml). The paper gives
# numbers for few of them: about 3,000 samples and 10,000 critic updates on the real robot, and qpOASES through
# ACADO's real-time iteration. The others are DVMPC's documented defaults.
#
# policy_kwargs is a string that RL Zoo evaluates (as in its own files), so each run gets a fresh dict; the Python
# comments inside it are part of that string. replay_buffer_kwargs is read as it stands.

# The module whose import registers the env ids below; dvmpc-zoo imports it (RL Zoo ignores this key).
gym_packages: [ugv_envs, cartpole_envs, dmc_envs]


# Dense reward -(x_e^2 + y_e^2), TDMPC roll-outs: the paper's main setting (Sections 3, 4.2-4.4; Appendix A).
UGV/PathTracking-v0:
  n_timesteps: 3000            # env steps; the paper's real robot converged with about 3,000 samples
  policy: MpcPolicy            # the MPC actor with the value critic V(s) and its Polyak target
  gamma: 0.98                  # discount of the n-step targets and of the MPC's stages (gamma^N weighs V(x_N))
  n_steps: 10                  # n of the n-step target R^(n) (paper eq. 4), from SB3's NStepReplayBuffer
  batch_size: 128              # minibatch M before mirror augmentation (the augmented batch has 2 M samples)
  train_freq: 1                # Z: train the critic every Z env steps (Algorithm 1, "if mod(t, Z) = 0")
  gradient_steps: 1            # critic updates per training (the paper: about 10,000 over about 3,000 samples)
  tau: 0.005                   # Polyak coefficient of the target critic: theta' <- (1 - tau) theta' + tau theta
  learning_rate: 1.0e-3        # Adam step size of the critic
  beta: 0.1                    # weight of the Jacobian penalty beta * mean(||dV/ds||^2) (Section 3.1)
  weight_decay: 1.0e-5         # lambda of the L2 term lambda * ||theta||^2 in the critic's loss
  learning_starts: 100         # env steps (driven by the MPC, never random) before the first critic update
  buffer_size: 20000           # replay capacity in transitions: the whole run fits
  policy_kwargs: |
    dict(
        mode="tdmpc",          # actor: reward stage cost + value as terminal cost (TDMPC); or naive, expert, dmpc
        horizon=5,             # MPC horizon N in steps of dt = 0.1 s: the value carries the rest (README, horizon study)
        qp_solver="hpipm",     # CasADi conic plugin for the SQP's QPs; the paper used qpOASES ("qpoases")
        sqp_iterations=1,      # SQP iterations per control step; 1 is the paper's real-time iteration
        mu=1e-3,               # Levenberg-Marquardt damping of the Gauss-Newton Hessian (Section 3.2)
        net_arch=[64, 64],     # hidden layers of the value network
        value_architecture="icnn",  # input-convex: V concave in its input, no spurious maximum off the data ("mlp": the paper's)
        value_envelope=0.7,    # fixed quadratic envelope: V falls off the data; with the goal peak, V's maximum is the goal
        value_curvature="auto",     # the value's exact (concave) Hessian in the QP, through a generalised Gauss-Newton
        value_stage="difference",   # DMPC's stage term: the exact value gain of a step ("lie": the paper's Lie derivative)
    )
  replay_buffer_kwargs:        # the paper's symmetry augmentation: each batch also enters mirrored about the path
    mirror_obs: "ugv_envs.symmetry:mirror_obs"        # observation mirror (y_e, psi_e, omega, preview dy, ... negated)
    mirror_action: "ugv_envs.symmetry:mirror_action"  # action mirror (the turn command negated)

# Sparse reward (-0.5 outside the 0.1 m box, else 0), DMPC roll-outs: the paper's sparse setting (Section 4.5). Besides
# the reward, the actor mode and the budget, one setting differs from the dense entry: the envelope, the value's prior,
# is stronger, since a sparse reward's data say nothing about the value away from the box (benchmarks/learning.py
# target4).
UGV/PathTrackingSparse-v0:
  n_timesteps: 20000           # env steps; sparse training takes longer (the paper: < 45 min on the robot)
  policy: MpcPolicy            # the MPC actor with the value critic V(s) and its Polyak target
  gamma: 0.98                  # discount of the n-step targets and of the MPC's stages
  n_steps: 10                  # n of the n-step target R^(n) (paper eq. 4)
  batch_size: 128              # minibatch M before mirror augmentation
  train_freq: 1                # Z: train the critic every Z env steps
  gradient_steps: 1            # critic updates per training
  tau: 0.005                   # Polyak coefficient of the target critic
  learning_rate: 1.0e-3        # Adam step size of the critic
  beta: 0.1                    # weight of the Jacobian penalty
  weight_decay: 1.0e-5         # lambda of the L2 term in the critic's loss
  learning_starts: 100         # env steps (driven by the MPC) before the first critic update
  buffer_size: 20000           # replay capacity in transitions: the whole run fits
  policy_kwargs: |
    dict(
        mode="dmpc",           # actor: the value as stage (exact value gain) and terminal cost (DMPC); no reward needed
        horizon=5,             # MPC horizon N in steps of dt = 0.1 s
        qp_solver="hpipm",     # CasADi conic plugin for the SQP's QPs
        sqp_iterations=1,      # SQP iterations per control step (the real-time iteration)
        mu=1e-3,               # Levenberg-Marquardt damping of the Gauss-Newton Hessian
        net_arch=[64, 64],     # hidden layers of the value network
        value_architecture="icnn",  # input-convex: V concave, its maximum at the goal (the box's centre, on the reference)
        value_envelope=1.0,    # the sparse entry's one setting: a stronger prior, the data saying nothing off the box
        value_curvature="auto",     # the value's exact (concave) Hessian in the QP
        value_stage="difference",   # DMPC's stage term: the exact value gain of a step
    )
  replay_buffer_kwargs:        # the paper's symmetry augmentation
    mirror_obs: "ugv_envs.symmetry:mirror_obs"        # observation mirror
    mirror_action: "ugv_envs.symmetry:mirror_action"  # action mirror

# Cart-pole swing-up (cartpole_envs, dt = 0.05 s, 200-step episodes), the project's second robot. The UGV's settings,
# re-timed: the same discount and n-step span per second (gamma 0.99 and n = 20 at 0.05 s are 0.98 and 10 at 0.1 s),
# and a 0.25 s horizon (N = 5), the horizon benchmark's choice: the value's prior knows the swing-up (the pole's
# energy in its input, cartpole_envs.prediction) and the catch (the LQR cost-to-go at the upright rest,
# sb3_dvmpc.mpc.lqr), so a plan needs to see past neither. The warm-start tolerance is wider than the UGV's because a lagged
# actuator moves the pole's rate off the nominal prediction, which would otherwise cold-start from a zero-force guess.
# The measured swing-up rates are in the README (A second robot).
CartPole/SwingUp-v0:
  n_timesteps: 10000           # env steps: 50 episodes of 10 s
  policy: MpcPolicy            # the MPC actor with the value critic V(s) and its Polyak target
  gamma: 0.99                  # discount of the n-step targets and of the MPC's stages (the UGV's 0.98 per 0.1 s)
  n_steps: 20                  # n of the n-step target R^(n): 1 s, as the UGV's 10 steps of 0.1 s
  batch_size: 128              # minibatch M before mirror augmentation (the augmented batch has 2 M samples)
  train_freq: 1                # Z: train the critic every Z env steps
  gradient_steps: 1            # critic updates per training
  tau: 0.005                   # Polyak coefficient of the target critic
  learning_rate: 1.0e-3        # Adam step size of the critic
  beta: 0.1                    # weight of the Jacobian penalty beta * mean(||dV/ds||^2)
  weight_decay: 1.0e-5         # lambda of the L2 term lambda * ||theta||^2 in the critic's loss
  learning_starts: 200         # env steps (driven by the MPC, never random) before the first critic update: 1 episode
  buffer_size: 20000           # replay capacity in transitions: the whole run fits
  policy_kwargs: |
    dict(
        mode="tdmpc",          # actor: reward stage cost + value as terminal cost (TDMPC)
        horizon=5,             # MPC horizon N in steps of dt = 0.05 s (0.25 s): the value carries the swing-up and the catch
        qp_solver="hpipm",     # CasADi conic plugin for the SQP's QPs
        sqp_iterations=1,      # SQP iterations per control step; 1 is the real-time iteration
        mu=1e-3,               # Levenberg-Marquardt damping of the Gauss-Newton Hessian
        warm_start_tolerance=1.0,   # max-norm gap (m, rad, m/s, rad/s) up to which the shifted plan is reused
        net_arch=[64, 64],     # hidden layers of the value network
        value_architecture="icnn",  # input-convex: V concave in its input (with the pole's energy), its maximum at the upright rest
        value_envelope=1.0,    # fixed quadratic envelope: V falls off the data
        value_lqr_weight=0.3,  # the LQR cost-to-go at the upright rest in the envelope: the catch a short plan needs
        value_curvature="auto",     # the value's exact (concave) Hessian in the QP
        value_stage="difference",   # DMPC's stage term (unused in tdmpc)
    )
  replay_buffer_kwargs:        # symmetry augmentation: each batch also enters mirrored about the rail's centre
    mirror_obs: "cartpole_envs.symmetry:mirror_obs"        # x, sin theta, the speeds and the forces negated
    mirror_action: "cartpole_envs.symmetry:mirror_action"  # the force command negated

# Sparse swing-up reward (0 while cos theta > 0.95 and |x| < 0.25 m, else -1), DMPC roll-outs: the dense settings
# with the reward, the actor mode, the horizon and the budget changed. The horizon is the horizon benchmark's choice:
# at 0.5 s the learned value carries the swing-up beyond the plan, where a 2 s plan on the learned value can reach a
# re-swing and drop the pole it caught (the README's cart-pole section has the figures).
CartPole/SwingUpSparse-v0:
  n_timesteps: 40000           # env steps: 200 episodes of 10 s
  policy: MpcPolicy            # the MPC actor with the value critic V(s) and its Polyak target
  gamma: 0.99                  # discount of the n-step targets and of the MPC's stages
  n_steps: 20                  # n of the n-step target R^(n)
  batch_size: 128              # minibatch M before mirror augmentation
  train_freq: 1                # Z: train the critic every Z env steps
  gradient_steps: 1            # critic updates per training
  tau: 0.005                   # Polyak coefficient of the target critic
  learning_rate: 1.0e-3        # Adam step size of the critic
  beta: 0.1                    # weight of the Jacobian penalty
  weight_decay: 1.0e-5         # lambda of the L2 term in the critic's loss
  learning_starts: 200         # env steps (driven by the MPC) before the first critic update
  buffer_size: 40000           # replay capacity in transitions: the whole run fits
  policy_kwargs: |
    dict(
        mode="dmpc",           # actor: the value as stage (exact value gain) and terminal cost (DMPC); no reward needed
        horizon=10,            # N in steps of 0.05 s (0.5 s): the value carries the swing-up (benchmarks/cartpole_horizons.py)
        qp_solver="hpipm",     # CasADi conic plugin for the SQP's QPs
        sqp_iterations=1,      # SQP iterations per control step (the real-time iteration)
        mu=1e-3,               # Levenberg-Marquardt damping of the Gauss-Newton Hessian
        warm_start_tolerance=1.0,   # max-norm gap up to which the shifted plan is reused
        net_arch=[64, 64],     # hidden layers of the value network
        value_architecture="icnn",  # input-convex: V concave, its maximum at the upright rest over the centre
        value_envelope=1.0,    # fixed quadratic envelope: V falls off the data
        value_curvature="auto",     # the value's exact (concave) Hessian in the QP
        value_stage="difference",   # DMPC's stage term: the exact value gain of a step
    )
  replay_buffer_kwargs:        # symmetry augmentation about the rail's centre
    mirror_obs: "cartpole_envs.symmetry:mirror_obs"        # observation mirror
    mirror_action: "cartpole_envs.symmetry:mirror_action"  # action mirror

# DeepMind Control's MuJoCo cart-pole (dmc_envs, the [dmc] extra): action repeat 5 (0.05 s, the cart-pole's period),
# 200-step episodes of 1000 DMC steps, DMC's reward summed over the repeat and shifted by -1 per DMC step (so <= 0, as
# the value's non-positive output assumes; evaluation reports DMC's own return). The cart-pole entries' settings, with
# a 1 s horizon (N = 20): the untrained DMPC swings up at N = 20 and not at N = 10 (benchmarks/dmc_cartpole.py). The
# budget is TD-MPC's 100k DMC steps (Hansen, Wang, Su, ICML 2022), 20k env steps. The dense entry plans with the value
# alone (DMPC) and the pole's energy error in the value input: untrained it swings up from every start, as the sparse
# entry's DMPC does, and the energy lets the concave value rank a swing that reaches the top above hanging still.
DMC/CartPoleSwingUp-v0:
  n_timesteps: 20000           # env steps: 100k DMC steps, 100 episodes
  env_kwargs:
    value_energy: true         # the prediction model's value input gains the pole's energy error (6 entries)
  policy: MpcPolicy            # the MPC actor with the value critic V(s) and its Polyak target
  gamma: 0.99                  # discount of the n-step targets and of the MPC's stages (per 0.05 s)
  n_steps: 20                  # n of the n-step target R^(n): 1 s
  batch_size: 128              # minibatch M before mirror augmentation (the augmented batch has 2 M samples)
  train_freq: 1                # Z: train the critic every Z env steps
  gradient_steps: 1            # critic updates per training
  tau: 0.005                   # Polyak coefficient of the target critic
  learning_rate: 1.0e-3        # Adam step size of the critic
  beta: 0.1                    # weight of the Jacobian penalty beta * mean(||dV/ds||^2)
  weight_decay: 1.0e-5         # lambda of the L2 term lambda * ||theta||^2 in the critic's loss
  learning_starts: 200         # env steps (driven by the MPC) before the first critic update: 1 episode
  buffer_size: 20000           # replay capacity in transitions: the whole run fits
  policy_kwargs: |
    dict(
        mode="dmpc",           # actor: the value as stage (exact value gain) and terminal cost (DMPC); the reward trains it
        horizon=20,            # MPC horizon N in steps of 0.05 s (1 s)
        qp_solver="hpipm",     # CasADi conic plugin for the SQP's QPs
        sqp_iterations=1,      # SQP iterations per control step (the real-time iteration)
        mu=1e-3,               # Levenberg-Marquardt damping of the Gauss-Newton Hessian
        warm_start_tolerance=1.0,   # max-norm gap (m, rad, m/s, rad/s) up to which the shifted plan is reused
        net_arch=[64, 64],     # hidden layers of the value network
        value_architecture="icnn",  # input-convex: V concave in its input, its maximum at the upright rest
        value_envelope=1.0,    # fixed quadratic envelope: V falls off the data
        value_curvature="auto",     # the value's exact (concave) Hessian in the QP
        value_stage="difference",   # DMPC's stage term: the exact value gain of a step
    )
  replay_buffer_kwargs:        # symmetry augmentation about the rail's centre (MuJoCo's cart-pole is mirror-symmetric)
    mirror_obs: "cartpole_envs.symmetry:mirror_obs"        # x, sin theta, the speeds and the forces negated
    mirror_action: "cartpole_envs.symmetry:mirror_action"  # the force command negated

# Sparse DMC reward (1 while cos theta >= 0.995 and |x| <= 0.25 m, else 0; shifted to 0 / -1 per DMC step), DMPC
# roll-outs (the value alone plans; the sparse reward is not differentiable): the dense entry's settings, with the
# five-entry value (its stored runs were made with it).
DMC/CartPoleSwingUpSparse-v0:
  n_timesteps: 20000           # env steps: 100k DMC steps, 100 episodes
  policy: MpcPolicy            # the MPC actor with the value critic V(s) and its Polyak target
  gamma: 0.99                  # discount of the n-step targets and of the MPC's stages
  n_steps: 20                  # n of the n-step target R^(n)
  batch_size: 128              # minibatch M before mirror augmentation
  train_freq: 1                # Z: train the critic every Z env steps
  gradient_steps: 1            # critic updates per training
  tau: 0.005                   # Polyak coefficient of the target critic
  learning_rate: 1.0e-3        # Adam step size of the critic
  beta: 0.1                    # weight of the Jacobian penalty
  weight_decay: 1.0e-5         # lambda of the L2 term in the critic's loss
  learning_starts: 200         # env steps (driven by the MPC) before the first critic update
  buffer_size: 20000           # replay capacity in transitions: the whole run fits
  policy_kwargs: |
    dict(
        mode="dmpc",           # actor: the value as stage (exact value gain) and terminal cost (DMPC); no reward needed
        horizon=20,            # N in steps of 0.05 s (1 s)
        qp_solver="hpipm",     # CasADi conic plugin for the SQP's QPs
        sqp_iterations=1,      # SQP iterations per control step (the real-time iteration)
        mu=1e-3,               # Levenberg-Marquardt damping of the Gauss-Newton Hessian
        warm_start_tolerance=1.0,   # max-norm gap up to which the shifted plan is reused
        net_arch=[64, 64],     # hidden layers of the value network
        value_architecture="icnn",  # input-convex: V concave, its maximum at the upright rest over the centre
        value_envelope=1.0,    # fixed quadratic envelope: V falls off the data
        value_curvature="auto",     # the value's exact (concave) Hessian in the QP
        value_stage="difference",   # DMPC's stage term: the exact value gain of a step
    )
  replay_buffer_kwargs:        # symmetry augmentation about the rail's centre
    mirror_obs: "cartpole_envs.symmetry:mirror_obs"        # observation mirror
    mirror_action: "cartpole_envs.symmetry:mirror_action"  # action mirror
