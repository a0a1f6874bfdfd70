# Seed study (issue 31): the falling σ ceiling (final-log-std-4.yaml) on seeds 1–5, chosen
# before the runs, 100 evaluation episodes each, on the 100 m table.
# armrl sweep deploy/experiments/seed-study/sweep-final-log-std-4.yaml --runs-dir runs
sweep: seed-study-final-log-std-4
seeds: [1, 2, 3, 4, 5]
eval_episodes: 100
experiments:
  - final-log-std-4.yaml
