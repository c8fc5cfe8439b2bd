# A DVMPC entry for your own robot, in RL Zoo's format: copy this file, rename the entry to your env's id, name the
# module that registers the id under gym_packages, and train with
#
#   dvmpc-zoo train --algo dvmpc --env MyRobot/Task-v0 -conf my_robot.yml
#
# The env must have a prediction_model() method (sb3_dvmpc/mpc/interface.py lists what the model supplies). Every
# hyperparameter the packaged entries (dvmpc.yml) use is here, set to DVMPC's defaults; the comments say what to
# re-time for your robot. dvmpc-zoo enjoy / record-video find the packages again in the run's args.yml.

# Modules whose import registers the ids below (dvmpc-zoo imports them; RL Zoo ignores this key).
gym_packages: [my_robot]

MyRobot/Task-v0:
  n_timesteps: 10000           # env steps of the run
  env_kwargs: {}               # arguments of your env (its prediction_model() may read them, e.g. a value input option)
  policy: MpcPolicy            # the MPC actor with the value critic V(s) and its Polyak target
  gamma: 0.98                  # discount of the n-step targets and of the MPC's stages; about 2-10 s of your dt
  n_steps: 10                  # n of the n-step target R^(n): about 1 s of your dt
  batch_size: 128              # minibatch before mirror augmentation (doubled when the model has mirror maps)
  train_freq: 1                # train the critic every this many env steps
  gradient_steps: 1            # critic updates per training
  tau: 0.005                   # Polyak coefficient of the target critic
  learning_rate: 1.0e-3        # Adam step size of the critic
  beta: 0.1                    # weight of the Jacobian penalty beta * mean(||dV/ds||^2)
  weight_decay: 1.0e-5         # lambda of the L2 term lambda * ||theta||^2 in the critic's loss
  learning_starts: 100         # env steps (driven by the MPC, never random) before the first critic update
  buffer_size: 20000           # replay capacity in transitions
  gate_every: 4000             # actor gate: the MPC takes the critic's weights only if they drive no worse (0: off)
  gate_first: 1000             # env steps to the first gate; the interval then doubles up to gate_every
  gate_episodes: 10            # seeded starts of each gate's evaluation (its env steps are counted apart)
  gate_to_replay: true         # the gate's episodes are replay data too (the critic sees its candidates' plans)
  gate_confirm_episodes: 10    # fresh starts a passing candidate must pass too, against the incumbent (0: none)
  policy_kwargs: |
    dict(
        mode="tdmpc",          # tdmpc needs a differentiable reward (reward_is_differentiable); "dmpc" for a sparse one
        horizon=5,             # MPC horizon N in steps of your model's dt, at most its max_horizon
        qp_solver="hpipm",     # CasADi conic plugin for the SQP's QPs ("qpoases": the paper's)
        sqp_iterations=1,      # SQP iterations per control step; 1 is the real-time iteration
        mu=1e-3,               # Levenberg-Marquardt damping of the Gauss-Newton Hessian
        warm_start_tolerance=0.2,   # max-norm gap (state units) up to which the shifted plan is reused
        net_arch=[64, 64],     # hidden layers of the value network (an int, a list, or dict(vf=[...]))
        value_architecture="icnn",  # input-convex: V concave in its input ("mlp": the paper's network)
        value_envelope=0.7,    # fixed quadratic envelope: V falls off the data (stronger for a sparse reward, e.g. 1.0)
        value_lqr_weight=0.0,  # > 0: the LQR cost-to-go at an unstable goal in the envelope (dense reward; the cart-pole's 0.3)
        value_curvature="auto",     # the value's exact (concave) Hessian in the QP
        value_stage="difference",   # DMPC's stage term: the exact value gain of a step ("lie": the paper's)
    )
  # Only with rewards > 0: the default value output is <= 0; add value_output="linear" to policy_kwargs.
  # Symmetry augmentation: DVMPC uses the model's mirror_obs / mirror_action when it has them; to name them here:
  # replay_buffer_kwargs:
  #   mirror_obs: "my_robot.symmetry:mirror_obs"
  #   mirror_action: "my_robot.symmetry:mirror_action"
