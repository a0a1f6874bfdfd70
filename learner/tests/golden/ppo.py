"""The PyTorch reference of armrl's PPO step (learner/src/ppo.rs), written for the golden test
`learner/tests/golden.rs`: seed 001's loss (PPO with a fixed KL penalty, §II-C and §III-E),

    L = -(L^CLIP - beta KL[pi_old, pi_new]) + c_V (V - V^target)^2 - c_H H[pi_new],

with separate policy and value MLPs (ReLU), the policy's log sigma a free parameter, and one
Adam over every parameter. Two Adam steps on two minibatches from fixed weights; writes the
weights before, each minibatch, the loss terms of each step, and the weights after to
`ppo.json` beside this file.

    python3 -m venv .venv && .venv/bin/pip install torch && .venv/bin/python ppo.py

With --bench it times instead one minibatch step (loss, backward, Adam) of the given shapes
and prints JSON, for `armrl bench ppo --torch PYTHON`.
"""
import argparse, json, math, pathlib, time
import torch
import torch.nn as nn
from torch.distributions import Normal, kl_divergence

OBS, HIDDEN, ACT, B = 5, [16, 16], 3, 32
HYPER = dict(clip_epsilon=0.2, kl_beta=0.01, entropy_coef=0.001, value_coef=0.5, lr=3e-4)


def mlp(inp, hidden, out):
    dims, layers = [inp] + hidden, []
    for a, b in zip(dims, dims[1:]):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers, nn.Linear(dims[-1], out))


def layers(seq):
    return [(m.weight.detach().tolist(), m.bias.detach().tolist())
            for m in seq if isinstance(m, nn.Linear)]


def snapshot(policy, log_std, value):
    return {"policy": layers(policy), "log_std": log_std.detach().tolist(), "value": layers(value)}


def loss_terms(policy, log_std, value, mb):
    mu = policy(mb["obs"])
    pi = Normal(mu, log_std.exp().expand_as(mu))
    log_pi = pi.log_prob(mb["action"]).sum(-1)
    r = torch.exp(log_pi - mb["log_pi_old"])
    adv = mb["advantage"]
    eps = HYPER["clip_epsilon"]
    l_clip = torch.min(r * adv, torch.clamp(r, 1 - eps, 1 + eps) * adv).mean()
    old = Normal(mb["mu_old"], mb["log_sigma_old"].exp().expand_as(mu))
    kl = kl_divergence(old, pi).sum(-1).mean()
    entropy = pi.entropy().sum(-1).mean()
    v = value(mb["obs"]).squeeze(-1)
    value_loss = ((v - mb["v_target"]) ** 2).mean()
    loss = (-(l_clip - HYPER["kl_beta"] * kl) + HYPER["value_coef"] * value_loss
            - HYPER["entropy_coef"] * entropy)
    clip_fraction = ((r - 1).abs() > eps).float().mean()
    return loss, dict(loss=loss.item(), l_clip=l_clip.item(), kl=kl.item(),
                      entropy=entropy.item(), value_loss=value_loss.item(),
                      clip_fraction=clip_fraction.item())


def main():
    torch.manual_seed(1)
    policy, value = mlp(OBS, HIDDEN, ACT), mlp(OBS, HIDDEN, 1)
    log_std = nn.Parameter(torch.full((ACT,), -0.5))
    before = snapshot(policy, log_std, value)
    # pi_old: the current policy's mean moved a little, log sigma 0.1 wider; actions drawn
    # from pi_old, so that some ratios fall outside the clip range.
    minibatches = []
    with torch.no_grad():
        for _ in range(2):
            obs = torch.randn(B, OBS)
            mu_old = policy(obs) + 0.3 * torch.randn(B, ACT)
            log_sigma_old = log_std.detach() + 0.1
            old = Normal(mu_old, log_sigma_old.exp().expand_as(mu_old))
            action = old.sample()
            minibatches.append(dict(
                obs=obs, action=action, log_pi_old=old.log_prob(action).sum(-1),
                mu_old=mu_old, log_sigma_old=log_sigma_old,
                advantage=torch.randn(B), v_target=torch.randn(B)))
    opt = torch.optim.Adam([*policy.parameters(), log_std, *value.parameters()], lr=HYPER["lr"])
    steps = []
    for mb in minibatches:
        loss, info = loss_terms(policy, log_std, value, mb)
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps.append(info)
    out = {
        "shapes": dict(obs=OBS, hidden=HIDDEN, action=ACT, batch=B),
        "hyper": HYPER,
        "before": before,
        "minibatches": [{k: v.flatten().tolist() for k, v in mb.items()} for mb in minibatches],
        "steps": steps,
        "after": snapshot(policy, log_std, value),
    }
    path = pathlib.Path(__file__).resolve().parent / "ppo.json"
    path.write_text(json.dumps(out))
    print(f"wrote {path}: {steps}")


def bench(args):
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    hidden = [args.hidden, args.hidden]
    policy, value = mlp(args.obs, hidden, args.act), mlp(args.obs, hidden, 1)
    log_std = nn.Parameter(torch.zeros(args.act))
    b = args.batch
    with torch.no_grad():
        obs = torch.randn(b, args.obs)
        mu_old = policy(obs)
        action = mu_old + torch.randn(b, args.act)
        old = Normal(mu_old, log_std.exp().expand_as(mu_old))
        mb = dict(obs=obs, action=action, log_pi_old=old.log_prob(action).sum(-1),
                  mu_old=mu_old, log_sigma_old=log_std.detach().clone(),
                  advantage=torch.randn(b), v_target=torch.randn(b))
    opt = torch.optim.Adam([*policy.parameters(), log_std, *value.parameters()], lr=HYPER["lr"])

    def step():
        loss, _ = loss_terms(policy, log_std, value, mb)
        opt.zero_grad()
        loss.backward()
        opt.step()

    for _ in range(20):
        step()
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(args.updates):
            step()
        times.append((time.perf_counter() - t0) * 1e3 / args.updates)
    times.sort()
    print(json.dumps(dict(ms_per_update_median=times[2], ms_per_update=times,
                          torch=torch.__version__, threads=args.threads, batch=b)))


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--bench", action="store_true")
    ap.add_argument("--obs", type=int, default=21)
    ap.add_argument("--act", type=int, default=6)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--updates", type=int, default=200)
    a = ap.parse_args()
    bench(a) if a.bench else main()
