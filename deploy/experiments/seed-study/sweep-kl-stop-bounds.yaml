# Seed study (issue 31): the KL stop with the bounds loss (kl-stop-bounds.yaml) on seeds 1–5,
# chosen before the runs, 100 evaluation episodes each, on the 100 m table.
# armrl sweep deploy/experiments/seed-study/sweep-kl-stop-bounds.yaml --runs-dir runs
sweep: seed-study-kl-stop-bounds
seeds: [1, 2, 3, 4, 5]
eval_episodes: 100
experiments:
  - kl-stop-bounds.yaml
