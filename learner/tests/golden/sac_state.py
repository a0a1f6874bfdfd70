#!/usr/bin/env python3
"""Expected numbers for armrl's golden SAC test (learner/tests/golden.rs).

One SAC update of torch_sac_reference.py's state networks (see
reference.py), from seeded weights on a fixed batch, with the two Gaussian draws
(a' ~ pi(.|s') and a~ ~ pi(.|s)) fixed. Writes sac_state.json beside this file: the shapes,
the initial weights, batch and noise, then the losses and every parameter after the update.

    python3 -m venv .venv && .venv/bin/pip install torch
    .venv/bin/python learner/tests/golden/sac_state.py
"""
import json, sys
import torch
from reference import here, ref, snapshot, one_update, flat

OBS, ACT, HIDDEN, B = 5, 2, 16, 8
GAMMA, TAU, LR = 0.99, 0.005, 3e-4
torch.manual_seed(7)
actor = ref.Actor(OBS, ACT, HIDDEN, None)
critic = ref.Critic(OBS, ACT, HIDDEN, None)
target = ref.Critic(OBS, ACT, HIDDEN, None)
target.load_state_dict(critic.state_dict())
log_alpha = torch.zeros(1, requires_grad=True)
target_entropy = -float(ACT)

obs, nobs = torch.randn(B, OBS), torch.randn(B, OBS)
act = torch.rand(B, ACT) * 2 - 1
rew = torch.randn(B, 1)
disc = (torch.rand(B, 1) > 0.25).float()
noise = [torch.randn(B, ACT), torch.randn(B, ACT)]  # a' first, then a~

before = snapshot(actor, critic, target, log_alpha)
losses, _ = one_update(actor, critic, target, log_alpha, LR, GAMMA, TAU, target_entropy,
                       obs, nobs, None, None, act, rew, disc, noise)
out = {
    "torch": torch.__version__,
    "shapes": {"obs": OBS, "act": ACT, "hidden": HIDDEN, "batch": B},
    "hyper": {"gamma": GAMMA, "tau": TAU, "lr": LR, "target_entropy": target_entropy},
    "batch": {"obs": flat(obs), "act": flat(act), "rew": flat(rew), "disc": flat(disc),
              "next_obs": flat(nobs)},
    "noise": {"next": flat(noise[0]), "current": flat(noise[1])},
    "before": before,
    "losses": losses,
    "after": snapshot(actor, critic, target, log_alpha),
}
(here / "sac_state.json").write_text(json.dumps(out) + "\n")
print("wrote", here / "sac_state.json", file=sys.stderr)
