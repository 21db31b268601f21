# PPO driving a logged agent of the replay env (default embedded recording) with
# highway-env's meta-actions; other vehicles replayed from the log (they do not react).
# A fifth of the agents are held out: evaluation drives only egos training never saw.
name: citysim-replay-ppo
seed: 0
env:
  id: glk_env/CitySimReplay-v0
  config:
    action:
      type: DiscreteMetaAction
    reactive: false
    duration: 15
    policy_frequency: 2
  n_envs: 2
  vec_env: subproc
  ego_holdout: 0.2
observation:
  variant: base
  vehicles: 5
  horizons_s: [1.0, 2.0, 3.0]
  score: [cv, glk-cv]
  # the IDM filter's 2 s convergence period (paper) is counted in updates: 4 at 2 Hz
  predictor_params:
    glk-idm: {min_observations: 4}
features:
  extractor: pooling
  pool: mean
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
