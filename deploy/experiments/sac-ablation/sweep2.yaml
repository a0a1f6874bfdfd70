# SAC ablation, second part: observation normalisation, n-step returns, and two updates per
# env step, on the main job's task and budget (170k env steps); 2 seeds, 50 eval episodes.
# armrl sweep deploy/experiments/sac-ablation/sweep2.yaml
sweep: sac-ablation-2
seeds: [1, 2]
eval_episodes: 50
experiments:
  - norm.yaml
  - norm-nstep3.yaml
  # norm-utd2.yaml ran in a sweep of its own (deploy/results/sac-ablation/utd2-results.md)
