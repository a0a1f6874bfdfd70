# Gymnasium's MuJoCo Pusher-v5 (7-DoF arm, 100-step episodes), stepped by Python actors
# (the armrl package: `python3 -m venv .venv && .venv/bin/pip install "./python[test]"`),
# learnt by armrl's SAC with CleanRL's sac_continuous_action.py settings: 256-256 MLPs,
# batch 256, one update per env step, 5000 random steps, policy lr 3e-4, Q and alpha lr
# 1e-3, automatic entropy tuning from alpha 1, gamma 0.99, tau 0.005, no observation
# normalisation, one-step returns. CleanRL's published figure: -22.45 +- 0.51 at 1M steps
# (Pusher-v4, 3 seeds).
#
#   armrl train deploy/experiments/gymnasium-pusher-v5-sac.yaml
#   .venv/bin/python -c "import armrl; print(armrl.eval('runs/gymnasium-pusher-v5-sac/<stamp>', 50))"
experiment: gymnasium-pusher-v5-sac
seed: 1
total_env_steps: 1000000

actors:
  count: 2
  mode: simulation
  learning_starts: 5000

env:
  task: gymnasium
  gymnasium:
    id: Pusher-v5
    python: ../../.venv/bin/python

replay:
  capacity: 1000000
  min_size_to_sample: 5000
  samples_per_insert: 256.0   # one update of 256 per env step
  error_buffer: 25600.0
  n_step: 1

learner:
  normalise_observations: false
  policy_average_updates: 0
  hidden: [256, 256]
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  actor_lr: 3.0e-4
  critic_lr: 1.0e-3
  alpha_lr: 1.0e-3
  init_alpha: 1.0
  threads: 1
  publish_weights_every: 10
  checkpoint_every: 20000
