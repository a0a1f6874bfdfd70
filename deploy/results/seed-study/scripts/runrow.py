# usage: runrow.py RUN_DIR... -> a markdown row per run: seed, env steps/s, wall, median, p90, <=1, <=2, joint-limit steps, bar
import json,sys,glob,os
for run in sys.argv[1:]:
    s=json.load(open(os.path.join(run,'summary.json')))
    cfg=open(os.path.join(run,'config.yaml')).read()
    seed=[l.split(':')[1].strip() for l in cfg.splitlines() if l.startswith('seed:')][0]
    ev=sorted(glob.glob(os.path.join(run,'eval-ppo-*.json')))
    ev=[e for e in ev if 'noise' not in e and 'newest' not in e][-1]
    e=json.load(open(ev)); d=sorted(e['distances_m']); n=len(d)
    med=e['final_distance_m']['median']; p90=e['final_distance_m']['p90']
    le1=sum(x<=.01 for x in d)/n; le2=sum(x<=.02 for x in d)/n
    jl=e['joint_limit_step_fraction']
    w=s['wall_time_s']; ok=med<=0.01 and le2>=0.9
    print('| %s | %s | %s | %d min %02d s | %.2f cm | %.1f cm | %d %% | %d %% | %.1f %% | %s |'%(os.path.basename(os.path.dirname(run.rstrip('/'))), seed, format(round(s['env_steps_per_s']),','), w//60, w%60, 100*med, 100*p90, round(100*le1), round(100*le2), 100*jl, 'yes' if ok else 'no'))
