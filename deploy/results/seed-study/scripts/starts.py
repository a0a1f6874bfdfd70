"""Start position of the object in each episode of an evaluation MCAP, beside its final
distance: which starts a policy leaves unpushed. usage: starts.py eval-*.mcap [cm]
(needs: pip install mcap foxglove-schemas-protobuf)."""
import json, math, sys
from mcap.reader import make_reader
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

path, bad_cm = sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 2.0
r = make_reader(open(path, 'rb'))
starts, finals, episode, seen = [], [], None, set()
for _, ch, m in r.iter_messages(topics=['/step', '/tf', '/episode']):
    if ch.topic == '/step':
        episode = json.loads(m.data)['episode']
    elif ch.topic == '/tf' and episode is not None and episode not in seen:
        p = FrameTransforms()
        p.ParseFromString(m.data)
        for t in p.transforms:
            if t.child_frame_id == 'object':
                starts.append((t.translation.x, t.translation.y))
                seen.add(episode)
    elif ch.topic == '/episode':
        finals.append(json.loads(m.data)['final_distance_m'])
goal = (0.0, 0.15)
rows = []
for (x, y), d in zip(starts, finals):
    # angle of the start around the origin (0 = +x, away from the base at x = -0.45; 90 = towards the goal)
    rows.append((math.degrees(math.atan2(y, x)) % 360, math.hypot(x, y) * 100, d * 100))
bad = [r for r in rows if r[2] > bad_cm]
print(f'{len(rows)} episodes, {len(bad)} beyond {bad_cm} cm')
for sector in range(0, 360, 45):
    inside = [r for r in rows if sector <= r[0] < sector + 45]
    nb = sum(r[2] > bad_cm for r in inside)
    print(f'start angle {sector:3d}-{sector + 45:3d} deg: {len(inside):3d} episodes, {nb:2d} beyond {bad_cm} cm')
for a, rad, d in sorted(bad):
    print(f'  angle {a:5.1f} deg, radius {rad:4.1f} cm -> final {d:5.1f} cm')
