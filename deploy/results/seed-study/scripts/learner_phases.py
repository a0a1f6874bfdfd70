import csv,sys,math
# usage: learner_phases.py learner.csv  -> per 4M-sample phase: KL at each batch's last step (p50, p99, share > 0.5),
# the policy's mean sigma (from the Gaussian entropy, 6 action dims), value loss p50/p99
r=list(csv.DictReader(open(sys.argv[1])))
A=6; c=0.5*math.log(2*math.pi*math.e)
def q(v,p): v=sorted(v); return v[min(len(v)-1,int(p*len(v)))]
edges=[0,2e6,5e6,10e6,15e6,20.1e6]
for lo,hi in zip(edges,edges[1:]):
    ch=[x for x in r if lo<=float(x['samples_total'])<hi]
    if not ch: continue
    kl=[float(x['kl']) for x in ch]; vl=[float(x['value_loss']) for x in ch]
    sig=math.exp(float(ch[-1]['entropy'])/A-c)
    print('%4.0f-%2.0fM  kl p50 %.3f p99 %.2f >0.5 %4.1f%%  sigma_end %.3f  vloss p50 %.2f p99 %.1f'%(lo/1e6,hi/1e6,q(kl,.5),q(kl,.99),100*sum(k>.5 for k in kl)/len(kl),sig,q(vl,.5),q(vl,.99)))
