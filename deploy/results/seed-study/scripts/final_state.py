# usage: final_state.py RUN_DIR EPISODES [noise_scales...]
# Runs the run's PPO policy (armrl Python package) on seeded episodes and reports, for the
# deterministic policy and sampled ones, the final object-goal distance and the error's
# direction: the component along the push (start -> goal) and across it. Noise scale k:
# the PPO mean plus k·σ·N(0,1) (k = 1: as the actors sample), σ from the environment variable
# SIGMA (JSON list, one per action element: the checkpoint's exp(ppo.log_std)). Needs the armrl
# Python package (target/python-ci/bin/python after .ci/run). Prints the env info keys once.
import sys, json, os, numpy as np, armrl
SIGMA = json.loads(os.environ["SIGMA"])
run, n = sys.argv[1], int(sys.argv[2]); scales=[float(x) for x in sys.argv[3:]] or [0.0, 1.0]
pol = armrl.load_policy(run)
SIG = np.array(SIGMA)
env = pol.make_env()
goal = np.array([0.0, 0.15])
obs, info = env.reset(seed=1)
print('info keys', sorted(info.keys()))
for k in scales:
    rng = np.random.default_rng(7)
    d, along, across = [], [], []
    for ep in range(n):
        obs, info = env.reset(seed=1000 + ep)
        start = np.array(obs[:2])
        u = (goal - start) / max(1e-9, np.linalg.norm(goal - start))
        done = False
        while not done:
            a = pol(obs)
            if k > 0:
                mean = np.asarray(a, dtype=np.float64)
                # the native policy gives the clipped mean; add noise around it (approximate
                # where the mean lies beyond the clip)
                a = np.clip(mean + k * SIG * rng.standard_normal(mean.shape), -1, 1).astype(np.float32)
            obs, r, term, trunc, info = env.step(a)
            done = term or trunc
        x = np.array(obs[:2]); e = x - goal
        d.append(np.linalg.norm(e)); along.append(float(e @ u)); across.append(float(e @ np.array([-u[1], u[0]])))
    d = np.array(d); al = np.array(along); ac = np.array(across)
    print('noise %.2f: median %.2f cm, <=1 %.0f%%, <=2 %.0f%% | along the push: median %.2f cm (negative: short) | across: median |.| %.2f cm' % (k, 100*np.median(d), 100*np.mean(d<=.01), 100*np.mean(d<=.02), 100*np.median(al), 100*np.median(np.abs(ac))))
