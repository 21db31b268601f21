# PPO driving a logged agent of the replay env (default embedded recording) with
# highway-env's meta-actions; other vehicles follow their logged paths with IDM speeds reacting to the ego.
# A fifth of the agents are held out: evaluation drives only egos training never saw.
# The ego-frame variant of citysim_replay_reactive_ppo.yaml (same task and learner): the
# Kinematics rows and the prediction features in the ego's heading frame, so a situation
# looks the same from whichever direction the ego approaches the junction (docs/rl.md).
name: citysim-replay-reactive-ego-ppo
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
    duration: 15
    policy_frequency: 2
    # The ego's lane follower and the IDM traffic integrated at 10 Hz (5 sub-steps per policy
    # step; highway-env sub-steps at 15 Hz). At the default, the policy's 2 Hz, highway-env's
    # lane-keeping controller is unstable: the ego weaved (heading change per step p95 1.3 rad,
    # lateral offset p95 1.0 m; at 10 Hz 0.04 rad and 0.1 m), IDM followers lost it as their
    # leader and ran into it, and always-SLOWER crashed in 30 % (training egos) / 40 %
    # (held-out egos) of episodes (at 10 Hz 7 % / 17 %): a crash penalty the policy could not
    # learn to avoid (docs/rl.md).
    simulation_frequency: 10
    # Kinematics in the ego's heading frame (x ahead, y to the left; the ego row 0, 0 and
    # its speed along / across its heading; headings relative to the ego's). In the
    # recording's world frame (citysim_replay_reactive_ppo.yaml) each of the ~40 training
    # egos approaches the junction from its own direction, and what PPO learned on them did
    # not carry over to held-out egos. +-50 m and +-20 m/s give O(1) features (highway-env's
    # defaults, x +-200 m and vx +-80 m/s, put urban traffic at |feature| < 0.2).
    observation:
      type: Kinematics
      frame: ego
      features_range: {x: [-50, 50], y: [-50, 50], vx: [-20, 20], vy: [-20, 20]}
  # Two envs stepped in the training process (DummyVecEnv), and two runs side by side for
  # both cores: PPO with 2 SubprocVecEnv workers trained at 240-305 env steps/s (base) and
  # 90-150 (+glk-cv) where 2 in-process envs ran 540-580 and 180-270 (same machine, same
  # minutes, interleaved; /tmp probe, docs/rl.md): each step's pipe round trip to a worker
  # cost more than the env step. The runs are the same either way (same env seeds).
  n_envs: 2
  vec_env: dummy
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
