name: av2-replay-reactive-ppo
seed: 1
env:
  id: glk_env/CitySimReplay-v0
  config:
    action:
      type: DiscreteMetaAction
    reactive: idm
    recording: /work/wt/rl/data/av2/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet
    duration: 8
    policy_frequency: 2
  n_envs: 2
  vec_env: subproc
  ego_holdout: 0.2
observation:
  variant: +glk-cv
  vehicles: 5
  horizons_s:
  - 1.0
  - 2.0
  - 3.0
  dict_obs: false
  score:
  - cv
  - glk-cv
  predictor_params:
    glk-idm:
      min_observations: 4
features:
  extractor: pooling
  pool: mean
  hidden: 64
  features_dim: 128
  heads: 2
algo:
  name: ppo
  total_timesteps: 20000
  net_arch:
  - 64
  - 64
  device: cpu
  kwargs:
    n_steps: 128
    batch_size: 64
    n_epochs: 5
    learning_rate: 0.0005
    gamma: 0.9
train:
  out_dir: runs
  run_dir: runs/rl_full/replay-reactive-av2/plus-glk-cv/seed1
  checkpoint_freq: 10000
  log_formats:
  - csv
  - tensorboard
  log_interval: 1
  verbose: 0
  torch_threads: 1
eval:
  episodes: 5
  seeds:
  - 10000
  - 10001
  - 10002
  env_config: {}
