# The second half of sweep-shipped.yaml (seeds 3–5), run apart from seeds 1–2 so that a
# build could go between them without sharing the cores with a run.
# armrl sweep deploy/experiments/seed-study/sweep-shipped-3-5.yaml --runs-dir runs
sweep: seed-study-shipped-3-5
seeds: [3, 4, 5]
eval_episodes: 100
experiments:
  - shipped-2026-12-22.yaml
