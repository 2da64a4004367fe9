# rl-baselines3-zoo (rl_zoo3) hyperparameters for PPO on FBGUreteroscope-v0.
#
#   python -m rl_zoo3.train --algo ppo --env FBGUreteroscope-v0 --gym-packages fbg_env \
#       --conf-file agents/hyperparams/ppo.yml --vec-env subproc \
#       --env-kwargs estimator:"'conv1d'" num_anatomies:3
#
# The estimator is an env constructor argument, so it goes on the command line (--env-kwargs):
# rl_zoo3's ExperimentManager passes every key it does not consume (n_envs, n_timesteps, policy
# strings, normalize, env_wrapper, callback, frame_stack, monitor_kwargs, ...) to the PPO
# constructor, so an `env_kwargs:` key here would fail with "unexpected keyword argument".
# These values match `fbg train-agent` (agents/sb3/config.py AgentTrainConfig defaults).
FBGUreteroscope-v0:
  n_envs: 2
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  n_steps: 512
  batch_size: 64
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  ent_coef: 0.0
  clip_range: 0.2
  policy_kwargs: "dict(net_arch=[64, 64])"
  monitor_kwargs: "dict(info_keywords=('is_success',))"
