"""Joint-limit occupancy of the recorded actor's training episodes over a run (run.mcap's
/joint_states, every step of about one episode in twenty), per stretch of the run: the
share of steps with a joint within MARGIN rad of a limit, per joint and side, as `armrl
eval` counts it. Limits are the built-in ur5_stick.urdf's (wrists ±2π since 2026-12-24)
unless given as lower:upper,... per joint, or `old` for the ±π wrists of the runs before.
usage: limits.py RUN_DIR|FILE.mcap [chunks] [margin_rad] [limits|old]
(needs: pip install mcap foxglove-schemas-protobuf)."""
import math, os, sys
from mcap.reader import make_reader
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates

run = sys.argv[1]
chunks = int(sys.argv[2]) if len(sys.argv) > 2 else 5
margin = float(sys.argv[3]) if len(sys.argv) > 3 else 0.05
PI = math.pi
arg = sys.argv[4] if len(sys.argv) > 4 else ''
wrist = PI if arg == 'old' else 2 * PI
limits = ([tuple(float(v) for v in p.split(':')) for p in arg.split(',')] if arg not in ('', 'old')
          else [(-PI, PI), (-PI, 0.0), (-PI, PI)] + [(-wrist, wrist)] * 3)
path = os.path.join(run, 'run.mcap') if os.path.isdir(run) else run
steps, names = [], None
for _, ch, m in make_reader(open(path, 'rb')).iter_messages(topics=['/joint_states']):
    j = JointStates()
    j.ParseFromString(m.data)
    names = names or [x.name for x in j.joints]
    steps.append([x.position for x in j.joints])
print(f'{len(steps)} recorded steps of {path}; within {margin} rad of a limit')
print('stretch   | any joint | ' + ' | '.join(f'{n[:12]} lo/hi' for n in names))
for k in range(chunks):
    part = steps[len(steps) * k // chunks: len(steps) * (k + 1) // chunks]
    at = [[(q[i] - lo <= margin, hi - q[i] <= margin) for i, (lo, hi) in enumerate(limits)] for q in part]
    anyj = sum(any(a or b for a, b in s) for s in at) / len(part)
    cols = [f'{100 * sum(s[i][0] for s in at) / len(part):5.1f}/{100 * sum(s[i][1] for s in at) / len(part):5.1f}'
            for i in range(len(limits))]
    print(f'{k / chunks:4.0%}-{(k + 1) / chunks:4.0%} | {100 * anyj:7.1f} % | ' + ' | '.join(f'{c:>18}' for c in cols))
