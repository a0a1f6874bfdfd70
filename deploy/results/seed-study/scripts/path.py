# The stick tip and the object every 25 steps in the episodes of an evaluation MCAP whose
# start angle (degrees around the origin) is one of those given. usage: path.py eval-*.mcap ANGLE...
import json, math, sys
from mcap.reader import make_reader
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
path = sys.argv[1]; want = [float(a) for a in sys.argv[2:]]
r = make_reader(open(path, 'rb'))
ep = None; data = {}
for _, ch, m in r.iter_messages(topics=['/step', '/tf', '/joint_states']):
    if ch.topic == '/step':
        ep = json.loads(m.data)['episode']
    elif ch.topic == '/tf' and ep is not None:
        p = FrameTransforms(); p.ParseFromString(m.data)
        f = {t.child_frame_id: (t.translation.x, t.translation.y, t.translation.z) for t in p.transforms}
        data.setdefault(ep, []).append((f['end_effector'], f['object']))
for e, seq in data.items():
    ox, oy, _ = seq[0][1]
    a = math.degrees(math.atan2(oy, ox)) % 360
    if not any(abs(a - w) < 0.2 for w in want): continue
    print(f'episode {e}: start angle {a:.1f}, object ({ox*100:.1f}, {oy*100:.1f}) cm')
    for k in range(0, len(seq), 25):
        (ex, ey, ez), (x, y, z) = seq[k]
        print(f'  step {k:3d}: tip ({ex*100:6.1f}, {ey*100:6.1f}, {ez*100:5.1f}) cm, object ({x*100:6.1f}, {y*100:6.1f}, {z*100:4.1f}), tip-object {math.dist((ex,ey),(x,y))*100:5.1f} cm')
