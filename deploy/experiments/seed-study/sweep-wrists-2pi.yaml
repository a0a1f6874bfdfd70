# Seed study (issue 31 part 5): the main job's file as it is, on the arm whose wrist joints
# have the real UR5's ±2π range (ur5_stick.urdf; until 2026-12-24 they stopped at ±π, and
# seed 5 rested wrist_1 on that stop in 78 % of its steps). Seeds 1–5, chosen before the
# runs, 100 evaluation episodes each.
# armrl sweep deploy/experiments/seed-study/sweep-wrists-2pi.yaml --runs-dir runs
sweep: seed-study-wrists-2pi
seeds: [1, 2, 3, 4, 5]
eval_episodes: 100
experiments:
  - ../pusher-cube-jointvel.yaml
