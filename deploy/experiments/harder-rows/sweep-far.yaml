# Issue 31 part 3: the far start (all joints at the centre of their range) with the cube
# under joint velocity control (the paper's Fig. 6), the main job's learner (grid-main/) at 30M env steps
# (about 23 minutes on the AMD EPYC VM), 3 seeds, 100 evaluation episodes each. The bar:
# median ≤ 2 cm on every seed.
# armrl sweep deploy/experiments/harder-rows/sweep-far.yaml --runs-dir runs
sweep: harder-rows-far
seeds: [1, 2, 3]
total_env_steps: 30000000
eval_episodes: 100
experiments:
  - ../grid-main/main-cube-jointvel-far.yaml
