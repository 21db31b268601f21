# PPO on intersection-v2 (13 s episodes, 15 observed vehicles with headings).
name: intersection-ppo
seed: 0
env:
  id: intersection-v2
  config:
    duration: 13
  n_envs: 2
  vec_env: subproc
observation:
  variant: base
  vehicles: 15
  horizons_s: [1.0, 2.0, 3.0]
  score: [cv, glk-cv]
  # the IDM filter's 2 s convergence period (paper) is counted in updates: 2 at 1 Hz
  predictor_params:
    glk-idm: {min_observations: 2}
features:
  extractor: attention
  heads: 2
algo:
  name: ppo
  total_timesteps: 20000
  net_arch: [64, 64]
  kwargs:
    n_steps: 128
    batch_size: 64
    n_epochs: 5
    learning_rate: 0.0005
    gamma: 0.9
train:
  out_dir: runs
eval:
  episodes: 5
  seeds: [10000, 10001, 10002]
