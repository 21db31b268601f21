# DQN on highway-fast-v0 (20 s episodes).
name: highway-fast-dqn
seed: 0
env:
  id: highway-fast-v0
  config:
    duration: 20
  n_envs: 2
  vec_env: subproc
observation:
  variant: base
  vehicles: 5
  horizons_s: [1.0, 2.0, 3.0]
  score: [cv, glk-cv]
  # the IDM filter's 2 s convergence period (paper) is counted in updates: 2 at 1 Hz
  predictor_params:
    glk-idm: {min_observations: 2}
features:
  extractor: pooling
  pool: mean
algo:
  name: dqn
  total_timesteps: 20000
  net_arch: [128, 128]
  kwargs:
    learning_rate: 0.0005
    buffer_size: 15000
    learning_starts: 200
    batch_size: 32
    gamma: 0.8
    train_freq: 1
    gradient_steps: 1
    target_update_interval: 50
    exploration_fraction: 0.3
train:
  out_dir: runs
  checkpoint_freq: 10000
  log_interval: 4
eval:
  episodes: 5
  seeds: [10000, 10001, 10002]
