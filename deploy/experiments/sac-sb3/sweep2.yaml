# Issue 31 part 6, second sweep: one-actor.yaml and log-std-5-5.yaml together, seeds 1-3
# (chosen before the runs), as sweep.yaml.
# armrl sweep deploy/experiments/sac-sb3/sweep2.yaml --runs-dir runs
sweep: sac-sb3-2
seeds: [1, 2, 3]
eval_episodes: 100
experiments:
  - one-actor-log-std.yaml
