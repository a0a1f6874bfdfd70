#!/usr/bin/env python3
"""Keeps the finished runs of a part of the grid sweep in the repository: for every completed
run of `armrl sweep`'s RESULTS.json at its full budget, its final evaluation and summary into
grid-main/reports/ (eval-<experiment>-seed<S>.json, summary-...), its training episodes into
grid-main/episodes/<experiment>/<run>/ (keep_episodes.py), and one line of figures per run:

    python3 deploy/results/grid-main/keep.py /work/runs/sweeps/<sweep>/<stamp>/results.json
"""
import glob
import json
import os
import shutil
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
BUDGET = 20_000_000


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for results in sys.argv[1:]:
        for r in json.load(open(results)):
            exp, seed, run = r["experiment"], r["seed"], r["run_dir"]
            if r["status"] != "completed" or r["env_steps"] < BUDGET:
                print(f"{exp} seed {seed}: {r['status']} at {r['env_steps']} env steps, not kept")
                continue
            evals = [p for p in glob.glob(os.path.join(run, "eval-*.json")) if not p.endswith("-newest.json")]
            if not evals:
                print(f"{exp} seed {seed}: no evaluation report in {run}, not kept")
                continue
            kept = os.path.join(HERE, "episodes", exp, os.path.basename(os.path.normpath(run)), "episodes.csv.xz")
            if os.path.exists(kept):
                continue  # kept by an earlier call
            reports = os.path.join(HERE, "reports")
            os.makedirs(reports, exist_ok=True)
            shutil.copy(max(evals), os.path.join(reports, f"eval-{exp}-seed{seed}.json"))
            shutil.copy(os.path.join(run, "summary.json"), os.path.join(reports, f"summary-{exp}-seed{seed}.json"))
            subprocess.run([sys.executable, os.path.join(HERE, "..", "scripts", "keep_episodes.py"), run,
                            "--out", os.path.join(HERE, "episodes"), "--experiment", exp], check=True)
            wall = r["wall_time_s"]
            print(f"{exp} seed {seed}: {100 * r['eval_median_distance_m']:.2f} cm median, "
                  f"p90 {100 * r['eval_p90_distance_m']:.1f} cm, {100 * r['eval_success_1cm']:.0f} % <=1 cm, "
                  f"{100 * r['eval_success_2cm']:.0f} % <=2 cm, limits {100 * r['eval_joint_limit_fraction']:.1f} %, "
                  f"{int(wall // 60)} min {int(wall % 60):02d} s ({r['env_steps'] / wall / 1000:.1f}k/s)")


if __name__ == "__main__":
    main()
