# PPO on highway-fast-v0 (20 s episodes), the main comparison env.
name: highway-fast-ppo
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
  hidden: 64
  features_dim: 128
algo:
  name: ppo
  total_timesteps: 20000
  net_arch: [64, 64]
  kwargs:
    n_steps: 128
    batch_size: 64
    n_epochs: 5
    learning_rate: 0.0005
    gamma: 0.8
train:
  out_dir: runs
  checkpoint_freq: 10000
eval:
  episodes: 5
  seeds: [10000, 10001, 10002]
