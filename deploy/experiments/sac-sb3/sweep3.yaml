# Issue 31 part 6, third sweep: the normaliser's statistics from inserted observations
# (inserted.yaml), alone and with log sigma in [-5, 5] (inserted-log-std.yaml), seeds 1-3
# (chosen before the runs), as sweep.yaml.
# armrl sweep deploy/experiments/sac-sb3/sweep3.yaml --runs-dir runs
sweep: sac-sb3-3
seeds: [1, 2, 3]
eval_episodes: 100
experiments:
  - inserted.yaml
  - inserted-log-std.yaml
