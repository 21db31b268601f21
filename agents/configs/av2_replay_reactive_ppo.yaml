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
    # Speed set points only (SLOWER / IDLE / FASTER), 0-12 m/s in 3 m/s steps: the reward
    # pays nothing above 12 m/s (reward_speed_range), lane changes in recorded junction
    # traffic are mostly no-ops (three of the five meta-actions then do the same thing, and a
    # near-uniform policy's argmax was one of them), and set points of 15-30 m/s made
    # exploration a string of crashes (docs/rl.md).
    action:
      type: DiscreteMetaAction
      lateral: false
      target_speeds: [0, 3, 6, 9, 12]
    reactive: "idm"
    recording: data/av2/scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet
    duration: 8
    policy_frequency: 2
    # the fixes of citysim_replay_reactive_ppo.yaml (docs/rl.md): IDM integrated at 10 Hz,
    # Kinematics features of O(1)
    simulation_frequency: 10
    observation:
      type: Kinematics
      features_range: {x: [-50, 50], y: [-50, 50], vx: [-20, 20], vy: [-20, 20]}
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
    # 10 epochs over 512-step rollouts: with 5 epochs over 256 the updates moved the policy
    # by a KL of about 0.003 and it was still near-uniform after 15000 steps (docs/rl.md)
    n_steps: 256
    batch_size: 64
    n_epochs: 10
    learning_rate: 0.0005
    gamma: 0.9
train:
  out_dir: runs
eval:
  episodes: 5
  seeds: [10000, 10001, 10002]
