# usage: final_reach.py RUN_DIR EPISODES -> the stick tip's distance from the object's centre
# at the end (from eq. 17's reach term) and the final object-goal distance, deterministic policy
import sys, numpy as np, armrl
pol = armrl.load_policy(sys.argv[1]); env = pol.make_env(); n = int(sys.argv[2])
def dist_cm(r): return float(np.sqrt(max(0.0, -np.log(max(1e-9, 1 + r)) / 0.01)))
rows = []
for ep in range(n):
    obs, info = env.reset(seed=1000 + ep); done = False; t = 0; moved_at = None; x0 = np.array(obs[:2])
    reach = []
    while not done:
        obs, r, term, trunc, info = env.step(pol(obs)); done = term or trunc; t += 1
        reach.append(dist_cm(info['reward_reach']))
        if moved_at is None and np.linalg.norm(np.array(obs[:2]) - x0) > 0.002: moved_at = t
    rows.append((100 * info['task_distance_m'], reach[-1], np.median(reach[-100:]), moved_at, obs[2]))
rows.sort()
for r in rows[:: max(1, n // 12)]:
    print('goal %.2f cm | tip-object at end %.2f cm, median of last 100 steps %.2f cm | object first moved at step %s | object z %.3f' % r)
