# PPO-Lagrangian on FBGUreteroscope-v0, from scratch (no behaviour cloning), in
# rl-baselines3-zoo (rl_zoo3) format. `fbg train-agent --tuned` reads this file (flags given on
# its command line win); the README's learning curves come from it.
#
#   python -m rl_zoo3.train --algo ppo --env FBGUreteroscope-v0 --gym-packages fbg_env \
#       --conf-file agents/hyperparams/ppo.yml --vec-env subproc
#
# (rl_zoo3 runs one process per env; `fbg train-agent` steps the 16 scopes together in one
# process, agents/sb3/vector.py, which is what the README's wall times are for.)
#
# The cost constraint: the env's fixed force penalty is switched off (task_config) and the
# Lagrangian wrapper subtracts lambda * cost, lambda rising by dual ascent while more than
# cost_limit of the steps exceed the force limit (agents/constrained.py). Observations are
# normalised (their statistics are saved inside the model by `fbg train-agent`; rl_zoo3 writes
# its own vecnormalize.pkl).
# The entropy bonus (ent_coef 0.01) keeps the seeds exploring: without it two of three stalled
# short of the 3 mm radius (README, "Reinforcement learning from scratch").
FBGUreteroscope-v0:
  n_envs: 16
  n_timesteps: !!float 5e5
  policy: 'MlpPolicy'
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.995
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  policy_kwargs:
    net_arch: [128, 128]
    log_std_init: -1.0
  normalize:
    norm_obs: true
    norm_reward: true
  env_wrapper:
    - agents.constrained.LagrangianCostWrapper:
        cost_limit: 0.01
        lambda_init: 0.1
        lambda_lr: 0.05
  env_kwargs:
    # the recommended estimator (estimators.registry.RECOMMENDED_ESTIMATOR): with it six PPO
    # seeds of six reach 90-100 %, with conv1d_kidney two of six (README)
    estimator: conv1d_kidney_location
    num_anatomies: 3
    task_config:
      force_penalty_per_n: 0.0
  # a string rl_zoo3 evaluates (Monitor needs a tuple); fbg train-agent ignores it
  monitor_kwargs: "dict(info_keywords=('is_success',))"
