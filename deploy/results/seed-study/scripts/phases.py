"""Where a run's training time goes, from the recorded actor's training episodes of its
run.mcap (every step of about one episode in twenty): per stretch of the run, how many
episodes bring the stick's tip near the object (eq. 17's reach term gives the tip–object
centre distance), at which step they first do, how many move the object, and where it ends.
The far start has the arm learn to reach down to the object before it can learn to push it:
this tells the two phases apart.
usage: phases.py RUN_DIR [chunks] [near_cm]   (a run dir or an eval dir holding run.mcap /
eval.mcap; needs: pip install mcap)."""
import json, math, os, statistics, sys
from mcap.reader import make_reader

run = sys.argv[1]
chunks = int(sys.argv[2]) if len(sys.argv) > 2 else 5
near_cm = float(sys.argv[3]) if len(sys.argv) > 3 else 4.0
D_PER_CM2, C = 0.01, 1.0  # eq. 17 as the paper sets it (the main job's file)
path = next(os.path.join(run, f) for f in ('run.mcap', 'eval.mcap') if os.path.exists(os.path.join(run, f)))


def reach_cm(term):
    # term = c (exp(-d x^2) - 1): x = sqrt(-ln(1 + term / c) / d); saturates far away.
    v = 1.0 + term / C
    return math.sqrt(-math.log(v) / D_PER_CM2) if v > 1e-30 else float('inf')


# One row per episode: [first step within near_cm, min tip distance, start tip distance,
# first goal distance, final goal distance, steps].
eps = []
for _, ch, m in make_reader(open(path, 'rb')).iter_messages(topics=['/step']):
    s = json.loads(m.data)
    if s['step'] == 0 or not eps:
        eps.append([None, float('inf'), None, None, None, 0])
    e = eps[-1]
    if e[3] is None:
        e[3] = 100 * s['distance_m']
    if s['step'] == 0:
        continue  # the reset's step carries no reward terms
    d = reach_cm(s['reward_reach'])
    if e[2] is None:
        e[2] = d
    e[1] = min(e[1], d)
    if e[0] is None and d <= near_cm:
        e[0] = s['step']
    e[4] = 100 * s['distance_m']
    e[5] = s['step']
eps = [e for e in eps if e[5] > 0]
if not eps:
    sys.exit('no recorded steps in ' + path)


def med(xs):
    return f'{statistics.median(xs):6.1f}' if xs else '     —'


print(f'{len(eps)} recorded episodes of {path}; "near": tip within {near_cm:g} cm of the object centre')
print('stretch   |    n | tip at start | min tip | reached | first step | moved >=1cm | final median | <=2cm')
for k in range(chunks):
    part = eps[len(eps) * k // chunks: len(eps) * (k + 1) // chunks]
    if not part:
        continue
    reached = [e for e in part if e[0] is not None]
    moved = [e for e in part if abs(e[4] - e[3]) >= 1.0]
    fin = [e[4] for e in part]
    print(f'{k / chunks:4.0%}-{(k + 1) / chunks:4.0%} | {len(part):4d} | {med([e[2] for e in part])} cm | '
          f'{med([e[1] for e in part])} cm | {100 * len(reached) / len(part):5.1f} % | '
          f'{med([e[0] for e in reached])} | {100 * len(moved) / len(part):9.1f} % | '
          f'{med(fin)} cm | {100 * sum(f <= 2 for f in fin) / len(fin):3.0f} %')
