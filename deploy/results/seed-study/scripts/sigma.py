import csv, math, sys
# usage: sigma.py learner.csv [chunks] -> per chunk: env steps, the policy's mean log σ (from
# the Gaussian's entropy, action_dim 6), its σ, KL p50/p99 and value loss p50.
rows = list(csv.DictReader(open(sys.argv[1])))
k = int(sys.argv[2]) if len(sys.argv) > 2 else 10
dim = int(sys.argv[3]) if len(sys.argv) > 3 else 6
c = max(1, len(rows) // k)
q = lambda v, p: sorted(v)[min(len(v) - 1, int(p * len(v)))]
for i in range(0, len(rows), c):
    ch = rows[i:i + c]
    ls = [float(r['entropy']) / dim - 0.5 * math.log(2 * math.pi * math.e) for r in ch]
    kl = [float(r['kl']) for r in ch]
    vl = [float(r['value_loss']) for r in ch]
    m = sum(ls) / len(ls)
    print('%5.1fM  log σ %6.2f (σ %.3f)  KL p50 %.3f p99 %.2f  value loss p50 %.2f' % (
        int(ch[-1]['samples_total']) / 1e6, m, math.exp(m), q(kl, .5), q(kl, .99), q(vl, .5)))
