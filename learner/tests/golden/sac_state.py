#!/usr/bin/env python3
"""Expected numbers for armrl's golden SAC test (learner/tests/golden.rs).

One SAC update of ../shared/bench/torch_sac_reference.py's state networks (its classes and
its `update`, unchanged), from seeded weights on a fixed batch, with the two Gaussian
draws (a' ~ pi(.|s') and a~ ~ pi(.|s)) fixed: torch.randn_like is replaced by a queue of
recorded noise, in the order the reference draws it. Writes sac_state.json beside this
file: the shapes, the initial weights, batch and noise, then the losses and every
parameter after the update.

    python3 -m venv .venv && .venv/bin/pip install torch
    .venv/bin/python learner/tests/golden/sac_state.py
"""
import importlib.util, json, pathlib, sys
import torch
import torch.nn.functional as F

here = pathlib.Path(__file__).resolve().parent
ref_path = here.parents[2] / ".." / "shared" / "bench" / "torch_sac_reference.py"
spec = importlib.util.spec_from_file_location("ref", ref_path)
ref = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ref)

OBS, ACT, HIDDEN, B = 5, 2, 16, 8
GAMMA, TAU, LR = 0.99, 0.005, 3e-4
torch.manual_seed(7)
actor = ref.Actor(OBS, ACT, HIDDEN, None)
critic = ref.Critic(OBS, ACT, HIDDEN, None)
target = ref.Critic(OBS, ACT, HIDDEN, None)
target.load_state_dict(critic.state_dict())
log_alpha = torch.zeros(1, requires_grad=True)
oa = torch.optim.Adam(actor.parameters(), lr=LR)
oc = torch.optim.Adam(critic.parameters(), lr=LR)
oal = torch.optim.Adam([log_alpha], lr=LR)
target_entropy = -float(ACT)

obs, nobs = torch.randn(B, OBS), torch.randn(B, OBS)
act = torch.rand(B, ACT) * 2 - 1
rew = torch.randn(B, 1)
disc = (torch.rand(B, 1) > 0.25).float()
noise = [torch.randn(B, ACT), torch.randn(B, ACT)]  # a' first, then a~


def mlp_layers(seq):
    """[(weight [out, in], bias [out])] of an nn.Sequential of Linear/ReLU."""
    return [(m.weight.detach().tolist(), m.bias.detach().tolist())
            for m in seq if isinstance(m, torch.nn.Linear)]


def snapshot():
    return {
        "actor": mlp_layers(actor.net),
        "q1": mlp_layers(critic.q1), "q2": mlp_layers(critic.q2),
        "target_q1": mlp_layers(target.q1), "target_q2": mlp_layers(target.q2),
        "log_alpha": log_alpha.item(),
    }


before = snapshot()
queue = list(noise)
torch.randn_like = lambda t: queue.pop(0)

# The reference's update, as written there, with its losses kept.
alpha = log_alpha.exp().detach()
with torch.no_grad():
    na, nlogp = actor(nobs, None)
    tq1, tq2 = target(nobs, None, na)
    y = rew + GAMMA * disc * (torch.min(tq1, tq2) - alpha * nlogp)
q1, q2 = critic(obs, None, act)
lc = F.mse_loss(q1, y) + F.mse_loss(q2, y)
oc.zero_grad(); lc.backward(); oc.step()
pa, logp = actor(obs, None)
for p in critic.parameters():
    p.requires_grad_(False)
pq1, pq2 = critic(obs, None, pa)
for p in critic.parameters():
    p.requires_grad_(True)
la = (alpha * logp - torch.min(pq1, pq2)).mean()
oa.zero_grad(); la.backward(); oa.step()
lal = -(log_alpha * (logp.detach() + target_entropy)).mean()
oal.zero_grad(); lal.backward(); oal.step()
with torch.no_grad():
    for p, tp in zip(critic.parameters(), target.parameters()):
        tp.mul_(1 - TAU).add_(TAU * p)
assert not queue, "the reference drew the noise it was given"

out = {
    "torch": torch.__version__,
    "shapes": {"obs": OBS, "act": ACT, "hidden": HIDDEN, "batch": B},
    "hyper": {"gamma": GAMMA, "tau": TAU, "lr": LR, "target_entropy": target_entropy},
    "batch": {"obs": obs.flatten().tolist(), "act": act.flatten().tolist(),
              "rew": rew.flatten().tolist(), "disc": disc.flatten().tolist(),
              "next_obs": nobs.flatten().tolist()},
    "noise": {"next": noise[0].flatten().tolist(), "current": noise[1].flatten().tolist()},
    "before": before,
    "losses": {"critic": lc.item(), "actor": la.item(),
               # The reference's L_alpha weights log alpha; armrl's (SAC eq. 18) weights
               # alpha = exp(log alpha). Both are given; their first Adam step is the same.
               "alpha_log_weighted": lal.item(),
               "alpha_exp_weighted": -(alpha * (logp.detach() + target_entropy)).mean().item(),
               "q1_mean": q1.mean().item(), "log_pi_mean": logp.mean().item()},
    "after": snapshot(),
}
(here / "sac_state.json").write_text(json.dumps(out) + "\n")
print("wrote", here / "sac_state.json", file=sys.stderr)
