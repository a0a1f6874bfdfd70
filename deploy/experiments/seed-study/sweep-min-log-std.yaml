# Issue 31's seed study, variant min_log_std -2.3 (σ ≥ 0.1). Seeds chosen before the runs:
# 1–5, run in this order (a session may stop after the first ones).
# armrl sweep deploy/experiments/seed-study/sweep-min-log-std.yaml --runs-dir runs
sweep: seed-study-min-log-std
seeds: [1, 2, 3, 4, 5]
eval_episodes: 100
experiments:
  - min-log-std-23.yaml
