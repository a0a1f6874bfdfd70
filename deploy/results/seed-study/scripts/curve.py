import csv,sys
# usage: curve.py episodes.csv [chunks]  -> per chunk: total env steps, wall, median final distance, joint-limit step fraction
rows=list(csv.DictReader(open(sys.argv[1])))
k=int(sys.argv[2]) if len(sys.argv)>2 else 20
n=len(rows); c=max(1,n//k)
for i in range(0,n,c):
    ch=rows[i:i+c]
    d=sorted(float(r['final_distance_m']) for r in ch)
    jl=sum(float(r['joint_limit_steps']) for r in ch)/(300*len(ch))
    print('%5.1fM %6.0fs med %.2f cm  le2 %.2f  jl %.3f'%(2*int(ch[-1]['actor_env_steps'])/1e6, float(ch[-1]['wall_time_s']), 100*d[len(d)//2], sum(x<=.02 for x in d)/len(d), jl))
