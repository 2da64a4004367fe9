# SAC-Lagrangian on FBGUreteroscope-v0, from scratch, in rl-baselines3-zoo (rl_zoo3) format.
# `fbg train-agent --algo sac --tuned` reads this file (flags given on its command line win).
#
#   python -m rl_zoo3.train --algo sac --env FBGUreteroscope-v0 --gym-packages fbg_env \
#       --conf-file agents/hyperparams/sac.yml --vec-env subproc
#
# The cost constraint and the normalisation are as in ppo.yml. Four gradient steps per vector
# step of 16 envs: an update-to-data ratio of 1/4 (SB3's 1 per vector step would be 1/16).
FBGUreteroscope-v0:
  n_envs: 16
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  learning_rate: !!float 3e-4
  batch_size: 256
  buffer_size: 1000000
  learning_starts: 10000
  train_freq: 1
  gradient_steps: 4
  tau: 0.005
  gamma: 0.99
  policy_kwargs:
    net_arch: [256, 256]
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
