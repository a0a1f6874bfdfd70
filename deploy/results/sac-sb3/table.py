#!/usr/bin/env python3
"""The tables of sac-sb3.md from the reports beside this file: per variant and budget, each
seed's median final distance, the median over seeds, and within 2 cm; SB3's rows from its
`sb3_baseline.py` reports (`sb3-pusher-sac-200k-seed{1,2,3}.json`, evaluated at 100k and
at 200k). `python3 deploy/results/sac-sb3/table.py [SEEDS]`: seeds 1..SEEDS (default 3); a
row is printed only when every one of them is there."""
import json
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def row(name, reports):
    med = [100 * r["final_distance_m"]["median"] for r in reports]
    p90 = [100 * r["final_distance_m"]["p90"] for r in reports]
    w2 = [100 * r["success_rate"]["within_2cm"] for r in reports]
    return (f"| {name} | " + " / ".join(f"{m:.2f}" for m in med) + f" cm | **{statistics.median(med):.2f} cm** | "
            + " / ".join(f"{p:.1f}" for p in p90) + " cm | " + " / ".join(f"{w:.0f}" for w in w2) + " % |")


def load(name):
    path = os.path.join(HERE, name)
    return json.load(open(path)) if os.path.exists(path) else None


SEEDS = tuple(range(1, 1 + (int(sys.argv[1]) if len(sys.argv) > 1 else 3)))
print(f"| learner | median per seed ({' / '.join(map(str, SEEDS))}) | median over seeds | p90 per seed | within 2 cm per seed |")
print("|---|---|---|---|---|")
for budget in ("100k", "200k"):
    sb3 = [load(f"sb3-pusher-sac-200k-seed{s}.json") for s in SEEDS]
    if all(sb3):
        reps = [r["evals"][0] if budget == "100k" else r["final_eval"] for r in sb3]
        print(row(f"SB3 SAC, {budget}", reps))
    for variant in ("base", "log-std-5-5", "one-actor", "one-actor-log-std", "inserted", "inserted-log-std"):
        for kind, suffix in (("averaged", ""), ("newest", "-newest")):
            reps = [load(f"{variant}-seed{s}-{budget}{suffix}.json") for s in SEEDS]
            if all(reps):
                print(row(f"armrl `{variant}`, {budget}, {kind} policy", reps))
