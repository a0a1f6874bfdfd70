# Issue 31 part 6, fourth sweep: seeds 4-6 (chosen before the runs) of the shipped file and
# of log sigma in [-5, 5], beside SB3's seeds 4-6, because at 3 seeds the files differ by
# no more than the seeds of one file do (deploy/results/sac-sb3.md).
# armrl sweep deploy/experiments/sac-sb3/sweep4.yaml --runs-dir runs
sweep: sac-sb3-4
seeds: [4, 5, 6]
eval_episodes: 100
experiments:
  - base.yaml
  - log-std-5-5.yaml
