# Where the stick tip ends against the object: over it (within 1.5 cm, above its centre), and
# the object's final height (a 4 cm cube rests at 2.00 cm). usage: ontop.py eval-*.mcap
# (needs: pip install mcap foxglove-schemas-protobuf)
import json, math, sys
from mcap.reader import make_reader
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
r = make_reader(open(sys.argv[1], 'rb'))
ep = None; last = {}
for _, ch, m in r.iter_messages(topics=['/step', '/tf']):
    if ch.topic == '/step':
        d = json.loads(m.data); ep = d['episode']; st = d['step']
    elif ch.topic == '/tf' and ep is not None and st == 299:
        p = FrameTransforms(); p.ParseFromString(m.data)
        f = {t.child_frame_id: (t.translation.x, t.translation.y, t.translation.z) for t in p.transforms}
        last[ep] = (f['end_effector'], f['object'])
on = [e for e, (t, o) in last.items() if math.dist(t[:2], o[:2]) < 1.5e-2 and t[2] > o[2]]
zs = sorted(o[2] * 100 for t, o in last.values())
print(f'{len(last)} episodes: tip over the cube at the end in {len(on)}; object height p10/p50/p90 {zs[len(zs)//10]:.2f}/{zs[len(zs)//2]:.2f}/{zs[9*len(zs)//10]:.2f} cm (rest 2.00)')
