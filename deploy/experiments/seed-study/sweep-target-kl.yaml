# Issue 31's seed study, variant target_kl 0.05 against the main job's file (baseline:
# deploy/results/main-job.md, seeds 1–6 at 20M). Seeds chosen before the runs: 1–5.
# armrl sweep deploy/experiments/seed-study/sweep-target-kl.yaml --runs-dir runs
sweep: seed-study-target-kl
seeds: [1, 2, 3, 4, 5]
eval_episodes: 100
experiments:
  - target-kl-005.yaml
