# PPO driving a logged agent of the replay env on the shipped Argoverse 2 scenario (11 s of a
# real intersection) with highway-env's meta-actions; other vehicles follow their logged paths
# with IDM speeds reacting to the ego. experiments/rl_compare.py sets env.config.recording to
# data/av2/scenario_*.parquet of the repository (a path relative to the working directory).
# A fifth of the agents are held out: evaluation drives only egos training never saw.
name: av2-replay-reactive-ppo
seed: 0
env:
  id: glk_env/CitySimReplay-v0
  config:
    action:
      type: DiscreteMetaAction
    reactive: "idm"
    recording: data/av2/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet
    duration: 8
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
