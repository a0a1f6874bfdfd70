import json,struct,sys
# usage: obsnorm.py ckpt.safetensors -> obs_norm mean/std of the first 3 features (object x, y, z)
for p in sys.argv[1:]:
    b=open(p,'rb').read(); n=struct.unpack('<Q',b[:8])[0]; h=json.loads(b[8:8+n]); base=8+n
    def t(k):
        o=h[k]['data_offsets']; return struct.unpack('<%df'%((o[1]-o[0])//4), b[base+o[0]:base+o[1]])
    print(p.split('/')[-1], 'count %d'%t('obs_norm.count')[0], 'mean', [round(x,3) for x in t('obs_norm.mean')[:3]], 'std', [round(x,3) for x in t('obs_norm.std')[:3]])
