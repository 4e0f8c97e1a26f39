# SAC on Gearshift: the defaults of `gearshift train --algo sac` and an rl-zoo3 hyperparameter
# file (python -m rl_zoo3.train --algo sac --env GearshiftRandom-v0 --gym-packages gearshift_env
# --conf-file agents/hyperparams/sac.yml). SB3's defaults with gamma close to 1 and a larger
# buffer warm-up; the learner sees the env's own "ranked" reward and decides every 10 env steps,
# as PPO (agents.zoo.EnvOptions). agents.shift_curve.ShiftCurve writes learning_curve.csv.
GearshiftRandom-v0: &gearshift
  n_envs: 4
  n_timesteps: !!float 1e6
  policy: MlpPolicy
  normalize: "{'norm_obs': True, 'norm_reward': False}"
  env_wrapper:
    - agents.zoo.EnvOptions:
        decision_every: 10
  callback:
    - agents.shift_curve.ShiftCurve:
        every: 20000
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.999
  learning_rate: !!float 3e-4
  learning_starts: 10000
  train_freq: 1
  gradient_steps: 1
  use_sde: false
  policy_kwargs:
    net_arch: [256, 256]
Gearshift-v0: *gearshift
