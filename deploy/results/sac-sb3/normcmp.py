#!/usr/bin/env python3
"""The observation normaliser of a SAC run against the statistics of the observations in its
replay snapshot, each counted once: per feature, (inserted mean - learner mean) / learner σ and
inserted σ / learner σ, over the whole snapshot and its last quarter (numpy).

    python3 normcmp.py RUN_DIR RUN_DIR/checkpoints/sac-NNNNNNNNNN.safetensors
"""
import sys, struct, json, numpy as np
run = sys.argv[1]; ckpt = sys.argv[2]
b = open(f"{run}/replay/snapshot.bin","rb").read()
off = 8+4+4+5*8+3*64*8
cap,o,a,fb,head,ln,items = struct.unpack_from("<7Q", b, off); off += 56
assert fb == 0
obs = np.frombuffer(b, dtype="<f4", count=ln*o, offset=off).reshape(ln, o)
# safetensors
raw = open(ckpt,"rb").read(); hl = struct.unpack_from("<Q", raw, 0)[0]; hdr = json.loads(raw[8:8+hl])
def t(name):
    h = hdr[name]; s,e = h["data_offsets"]; return np.frombuffer(raw[8+hl+s:8+hl+e], dtype="<f4")
m, s = t("obs_norm.mean"), t("obs_norm.std")
mi, si = obs.mean(0), np.maximum(obs.std(0), 1e-2)
late = obs[int(ln*0.75):]
ml, sl = late.mean(0), np.maximum(late.std(0), 1e-2)
print(f"rows {ln}, obs_dim {o}")
print("feat  (mean_ins-mean_smp)/std_smp  std_ins/std_smp   (mean_last25%-mean_smp)/std_smp  std_last/std_smp")
for f in range(o):
    print(f"{f:3d} {(mi[f]-m[f])/s[f]:+8.3f} {si[f]/s[f]:8.3f}   {(ml[f]-m[f])/s[f]:+8.3f} {sl[f]/s[f]:8.3f}")
