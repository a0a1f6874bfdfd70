# usage: finetune_prep.py SRC_RUN DST_RUN LOG_STD|keep [config overrides as key=value under learner.ppo / learner]
# Copies a PPO run directory (config, run.json, newest checkpoint, replay snapshot, csvs; not run.mcap),
# optionally sets every log sigma of the newest checkpoint to LOG_STD, and edits config.yaml lines.
import json, os, shutil, struct, sys, glob, re
src, dst, ls = sys.argv[1], sys.argv[2], sys.argv[3]
edits = dict(a.split('=', 1) for a in sys.argv[4:])
shutil.rmtree(dst, ignore_errors=True)
os.makedirs(os.path.join(dst, 'checkpoints'))
for f in os.listdir(src):
    p = os.path.join(src, f)
    if f in ('run.mcap', 'checkpoints') or f.endswith('.mcap'): continue
    (shutil.copytree if os.path.isdir(p) else shutil.copy2)(p, os.path.join(dst, f))
ck = sorted(glob.glob(os.path.join(src, 'checkpoints', '*.safetensors')))[-1]
b = bytearray(open(ck, 'rb').read()); n = struct.unpack('<Q', b[:8])[0]; h = json.loads(b[8:8+n]); base = 8 + n
if ls != 'keep':
    o = h['ppo.log_std']['data_offsets']; k = (o[1] - o[0]) // 4
    b[base+o[0]:base+o[1]] = struct.pack('<%df' % k, *([float(ls)] * k))
open(os.path.join(dst, 'checkpoints', os.path.basename(ck)), 'wb').write(b)
cfg = open(os.path.join(dst, 'config.yaml')).read()
for key, val in edits.items():
    cfg, c = re.subn(r'(?m)^(\s+%s:).*$' % re.escape(key), r'\g<1> %s' % val, cfg)
    assert c >= 1, key
open(os.path.join(dst, 'config.yaml'), 'w').write(cfg)
print('prepared', dst, 'from', ck)
