"""The recorded actor's training episodes of a run (run.mcap): each episode's object start
beside its final distance, per stretch of the run, split by where the cube starts: the
starts on the base's side (angle around the origin within ±SPAN deg of 180, at least R_MIN
cm out) against all others. Shows whether a run ever learns the rare starts, and when.
usage: trainstarts.py RUN_DIR [chunks] [span_deg] [r_min_cm]
(needs: pip install mcap foxglove-schemas-protobuf)."""
import json, math, sys, statistics
from mcap.reader import make_reader
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

run = sys.argv[1]
chunks = int(sys.argv[2]) if len(sys.argv) > 2 else 5
span = float(sys.argv[3]) if len(sys.argv) > 3 else 66.0
r_min = float(sys.argv[4]) if len(sys.argv) > 4 else 4.0
EPISODE_STEPS = 300  # the main job's episode_steps
r = make_reader(open(f'{run}/run.mcap', 'rb'))
# The recorder keeps every step of one episode in about twenty (/step, /tf): the start is
# the object's first pose, the final distance the last step's.
eps, episode = [], None
for _, ch, m in r.iter_messages(topics=['/step', '/tf']):
    if ch.topic == '/step':
        # Only the first and the last step of an episode are read (JSON ends with "step":N}).
        if m.data.endswith(b'"step":0}'):
            eps.append([None, None])
        elif eps and m.data.endswith(b'"step":%d}' % EPISODE_STEPS):
            eps[-1][1] = json.loads(m.data)['distance_m'] * 100
    elif eps and eps[-1][0] is None:
        p = FrameTransforms()
        p.ParseFromString(m.data)
        for t in p.transforms:
            if t.child_frame_id == 'object':
                eps[-1][0] = (t.translation.x, t.translation.y)
rows = [(i, s, d) for i, (s, d) in enumerate(eps) if s is not None and d is not None]
if not rows:
    sys.exit('no recorded episodes in ' + run)
t0, t1 = 0, len(eps)
def hard(s):
    a = math.degrees(math.atan2(s[1], s[0])) % 360
    return abs(a - 180) <= span and math.hypot(*s) * 100 >= r_min
def cell(ds):
    if not ds:
        return '      —      '
    return f'{len(ds):5d} {statistics.median(ds):5.2f} {100 * sum(d <= 2 for d in ds) / len(ds):3.0f}%'
print(f'{len(rows)} recorded episodes; hard: angle 180±{span:g} deg, radius >= {r_min:g} cm')
print('stretch                          | hard: n  median  <=2cm | others: n  median  <=2cm')
for k in range(chunks):
    lo, hi = t0 + (t1 - t0) * k / chunks, t0 + (t1 - t0) * (k + 1) / chunks
    part = [x for x in rows if lo <= x[0] <= hi]
    h = [d for _, s, d in part if hard(s)]
    o = [d for _, s, d in part if not hard(s)]
    print(f'{k / chunks:4.0%}-{(k + 1) / chunks:4.0%} of the recorded episodes | {cell(h)} | {cell(o)}')
