#!/usr/bin/env python3
"""One table row per report: Stable-Baselines3 reports of python/bench/sb3_baseline.py and
armrl eval reports (armrl eval / armrl.eval JSON), for deploy/results/python.md.

  python3 deploy/results/python/summarise.py deploy/results/python/*.json
"""
import json, sys

for path in sys.argv[1:]:
    r = json.load(open(path))
    if "final_eval" in r:  # an SB3 report
        rows = [(e["env_steps"], e["train_wall_s"], e) for e in r["evals"]] + [(r["env_steps"], r["train_wall_s"], r["final_eval"])]
        for steps, wall, e in rows:
            d = e["final_distance_m"]
            print(f"| {path} | SB3 {r['like']} | {steps:,} | {wall:,.0f} s | {e['mean_return']:.2f} | "
                  f"{100 * d['median']:.2f} cm | {100 * d['p90']:.2f} cm | {100 * e['success_rate']['within_2cm']:.0f} % |")
    else:
        d = r["final_distance_m"]
        print(f"| {path} | armrl | | | {r['mean_return']:.2f} | {100 * d['median']:.2f} cm | {100 * d['p90']:.2f} cm | "
              f"{100 * r['success_rate']['within_2cm']:.0f} % |")
