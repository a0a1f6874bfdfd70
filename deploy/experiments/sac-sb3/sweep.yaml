# Issue 31 part 6: armrl's SAC against SB3's on armrl/Pusher-v0 at 100k and 200k env steps
# (deploy/results/sac-sb3.md): the shipped SAC experiment and one change each, seeds 1-3
# (chosen before the runs), 100 evaluation episodes of the final policy; the checkpoint at
# 100k env steps is evaluated by hand (`armrl eval RUN --checkpoint
# RUN/checkpoints/sac-0000095000.safetensors --episodes 100`).
# armrl sweep deploy/experiments/sac-sb3/sweep.yaml --runs-dir runs
sweep: sac-sb3
seeds: [1, 2, 3]
eval_episodes: 100
experiments:
  - base.yaml
  - log-std-5-5.yaml
  - one-actor.yaml
