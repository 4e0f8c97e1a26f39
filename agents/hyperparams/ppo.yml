# PPO on Gearshift: the defaults of `gearshift train --algo ppo` and an rl-zoo3 hyperparameter
# file (python -m rl_zoo3.train --algo ppo --env GearshiftRandom-v0 --gym-packages gearshift_env
# --conf-file agents/hyperparams/ppo.yml). The learner sees the env's own "ranked" reward
# (failing never pays) and decides every 10 env steps, 40 decisions a shift (agents.zoo.EnvOptions,
# docs/agents.md: the ablation of reward and decision rate). Rollouts of 16 envs x 256 decisions,
# large batches, gamma close to 1. agents.shift_curve.ShiftCurve writes learning_curve.csv.
GearshiftRandom-v0: &gearshift
  n_envs: 16
  n_timesteps: !!float 4e6
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_wrapper:
    - agents.zoo.EnvOptions:
        decision_every: 10
  callback:
    - agents.shift_curve.ShiftCurve
  n_steps: 256
  batch_size: 512
  n_epochs: 10
  gamma: 0.999
  gae_lambda: 0.95
  learning_rate: !!float 3e-4
  clip_range: 0.2
  ent_coef: 0.0
  use_sde: false
  sde_sample_freq: -1
  policy_kwargs:
    net_arch: [128, 128]
Gearshift-v0: *gearshift
