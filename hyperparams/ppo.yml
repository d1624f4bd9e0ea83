# RL Zoo (rl_zoo3) hyperparameters for racing/Track-v0: the defaults of racing.agents.config.AgentConfig
# on the default env (19 uniform rays, the train track sweepfield). Train, then drive the zip it saves:
#   python -m rl_zoo3.train --algo ppo --env racing/Track-v0 --gym-packages racing --conf-file hyperparams/ppo.yml
#   racing evaluate --agent logs/ppo/racing-Track-v0_1/racing-Track-v0.zip
# Rewards only are normalised: the observations stay as the env gives them, so the zip drives without
# the vecnormalize.pkl beside it (a pickle, which racing never reads). tests/agents/test_zoo_hyperparams.py
# builds PPO from these keys.
racing/Track-v0:
  n_timesteps: !!float 3e5
  policy: "MlpPolicy"
  n_envs: 8
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  env_kwargs:
    track: "sweepfield"
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), activation_fn=nn.LeakyReLU, log_std_init=-0.5)"
