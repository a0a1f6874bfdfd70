# SAC on the main job's task (near cube, joint velocity), one fixed budget (the main job's
# 170k env steps), one change per row; 2 seeds each, 50 evaluation episodes per run.
# armrl sweep deploy/experiments/sac-ablation/sweep.yaml
sweep: sac-ablation
seeds: [1, 2]
eval_episodes: 50
experiments:
  - baseline.yaml
  - gamma-095.yaml
  - gamma-090.yaml
  - gamma-095-utd2.yaml
  - gamma-095-256.yaml
