name: citysim-replay-reactive-ppo
seed: 1
env:
  id: glk_env/CitySimReplay-v0
  config:
    action:
      type: DiscreteMetaAction
      lateral: false
      target_speeds:
      - 0
      - 3
      - 6
      - 9
      - 12
    reactive: idm
    duration: 15
    policy_frequency: 2
    simulation_frequency: 10
    observation:
      type: Kinematics
      features_range:
        x:
        - -50
        - 50
        y:
        - -50
        - 50
        vx:
        - -20
        - 20
        vy:
        - -20
        - 20
  n_envs: 2
  vec_env: subproc
  ego_holdout: 0.2
observation:
  variant: +oracle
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
    glk-cv:  # the glk-cv defaults when these runs were trained (before issue 15 part 4)
      sigma_cv2: 0.2
      sigma_ls2: 1.8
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
  total_timesteps: 15000
  net_arch:
  - 64
  - 64
  device: cpu
  kwargs:
    n_steps: 256
    batch_size: 64
    n_epochs: 10
    learning_rate: 0.0005
    gamma: 0.9
train:
  out_dir: runs
  run_dir: runs/rl_final/replay-reactive/plus-oracle/seed1
  checkpoint_freq: 7500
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
