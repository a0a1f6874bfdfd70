#!/usr/bin/env python3
"""grid-main.md's table from the reports beside this file: one row per row of the paper's
comparison, seeds 1 / 2 / 3 side by side (a seed not yet run is "–"), each beside the paper's
finding for the row. The main job's row (the near cube under joint velocity control) is the
seed study's seeds 1-3 (seed-study/eval-wrists-2pi-seed*.json).

    python3 deploy/results/grid-main/table.py [--write]

With --write the table in grid-main.md is replaced by the new one.
"""
import io
import json
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
SEEDS = (1, 2, 3)

# (experiment, row label, the paper's finding for the row: seed 001 §IV–V, worded as in ppo-grid.md)
ROWS = [
    ("main-cube-jointvel-near", "cube, near, joint velocity (the main job)", "joint velocity control learns fastest (cube)"),
    ("main-cube-jointpos-near", "cube, near, joint position", "joint velocity control learns fastest (cube)"),
    ("main-cube-eevel-near", "cube, near, end-effector velocity, full features", "end-effector velocity better near, end-effector position better far"),
    ("main-cube-eepos-near", "cube, near, end-effector position, full features", "end-effector velocity better near, end-effector position better far"),
    ("main-sphere-jointvel-near", "sphere, near, joint velocity", "on the sphere, velocity control reaches < 1 cm while position control fails"),
    ("main-sphere-jointpos-near", "sphere, near, joint position", "on the sphere, velocity control reaches < 1 cm while position control fails"),
    ("main-cube-jointvel-far", "cube, far, joint velocity", "far start: joint velocity learns (the paper's Fig. 6)"),
    ("main-cube-eevel-far", "cube, far, end-effector velocity, full features", "end-effector velocity better near, end-effector position better far"),
    ("main-cube-eepos-far", "cube, far, end-effector position, full features", "end-effector velocity better near, end-effector position better far"),
    ("main-cube-eevel-near-simple", "cube, near, end-effector velocity, simple features", "full features help end-effector position control only (velocity: no significant difference near)"),
    ("main-cube-eepos-near-simple", "cube, near, end-effector position, simple features", "full features help end-effector position control only (velocity: no significant difference near)"),
    # The rows of Figs. 6 and 8 the first grid did not run (sweep-far-rows.yaml, issue 35).
    ("main-cube-jointpos-far", "cube, far, joint position", "joint velocity control learns fastest; position control: a target each step the arm may not reach (Fig. 6)"),
    ("main-cube-eevel-far-simple", "cube, far, end-effector velocity, simple features", "velocity control from the far start does not converge, whatever the features (Fig. 8)"),
    ("main-cube-eepos-far-simple", "cube, far, end-effector position, simple features", "full features help end-effector position control (Fig. 8)"),
]


def load(path):
    return json.load(open(path)) if os.path.exists(path) else None


def reports(exp, seed):
    if exp == "main-cube-jointvel-near":
        base = os.path.join(HERE, "..", "seed-study")
        return load(os.path.join(base, f"eval-wrists-2pi-seed{seed}.json")), load(os.path.join(base, f"summary-wrists-2pi-seed{seed}.json"))
    return (load(os.path.join(HERE, "reports", f"eval-{exp}-seed{seed}.json")),
            load(os.path.join(HERE, "reports", f"summary-{exp}-seed{seed}.json")))


def cells(values, fmt):
    return " / ".join("–" if v is None else fmt(v) for v in values)


def main():
    print("| row (seeds 1 / 2 / 3) | median | p90 | within 1 cm | within 2 cm | joint-limit steps | wall-clock (env steps/s) | the paper's finding for the row |")
    print("|---|---|---|---|---|---|---|---|")
    for exp, label, finding in ROWS:
        got = [reports(exp, s) for s in SEEDS]
        ev = [e for e, _ in got]
        su = [s for _, s in got]
        if not any(ev):
            print(f"| {label} | to come | | | | | | {finding} |")
            continue
        pick = lambda f: [None if e is None else f(e) for e in ev]
        wall = [None if s is None else s for s in su]
        print(f"| {label} | "
              + cells(pick(lambda e: 100 * e["final_distance_m"]["median"]), lambda v: f"{v:.2f}") + " cm | "
              + cells(pick(lambda e: 100 * e["final_distance_m"]["p90"]), lambda v: f"{v:.1f}") + " cm | "
              + cells(pick(lambda e: 100 * e["success_rate"]["within_1cm"]), lambda v: f"{v:.0f}") + " % | "
              + cells(pick(lambda e: 100 * e["success_rate"]["within_2cm"]), lambda v: f"{v:.0f}") + " % | "
              + cells(pick(lambda e: 100 * e["joint_limit_step_fraction"]), lambda v: f"{v:.1f}") + " % | "
              + cells(wall, lambda s: f"{int(s['wall_time_s'] // 60)}:{int(s['wall_time_s'] % 60):02d} ({s['env_steps_per_s'] / 1000:.1f}k)")
              + f" | {finding} |")


def write():
    out = io.StringIO()
    sys.stdout, saved = out, sys.stdout
    try:
        main()
    finally:
        sys.stdout = saved
    path = os.path.join(HERE, "..", "grid-main.md")
    lines = open(path).read().split("\n")
    i = next(k for k, l in enumerate(lines) if l.startswith("| row (seeds 1 / 2 / 3)"))
    j = i
    while j < len(lines) and lines[j].startswith("|"):
        j += 1
    lines[i:j] = out.getvalue().rstrip("\n").split("\n")
    open(path, "w").write("\n".join(lines))


if __name__ == "__main__":
    write() if "--write" in sys.argv[1:] else main()
