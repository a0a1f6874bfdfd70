#!/usr/bin/env python3
"""Expected numbers for armrl's visual golden SAC test (learner/tests/golden.rs).

As sac_state.py, for the reference's visual networks (its Encoder, Actor and Critic, with
separate encoders for policy, critics and target critics) on 40x40 images, so the
published encoder's four convolutions still leave a 2x2 map. Writes sac_visual.json.

    .venv/bin/python learner/tests/golden/sac_visual.py
"""
import json, sys
import torch
from reference import here, ref, snapshot, one_update, flat

OBS, ACT, HIDDEN, B, H, W = 4, 2, 16, 4, 40, 40
GAMMA, TAU, LR = 0.99, 0.005, 3e-4
torch.manual_seed(11)
enc_a, enc_c, enc_t = ref.Encoder(3), ref.Encoder(3), ref.Encoder(3)
feat = OBS + 64
actor = ref.Actor(feat, ACT, HIDDEN, enc_a)
critic = ref.Critic(feat, ACT, HIDDEN, enc_c)
target = ref.Critic(feat, ACT, HIDDEN, enc_t)
target.load_state_dict(critic.state_dict())
log_alpha = torch.zeros(1, requires_grad=True)
target_entropy = -float(ACT)

obs, nobs = torch.randn(B, OBS), torch.randn(B, OBS)
img = torch.randint(0, 255, (B, 3, H, W), dtype=torch.uint8)
nimg = torch.randint(0, 255, (B, 3, H, W), dtype=torch.uint8)
act = torch.rand(B, ACT) * 2 - 1
rew = torch.randn(B, 1)
disc = torch.ones(B, 1)
noise = [torch.randn(B, ACT), torch.randn(B, ACT)]

before = snapshot(actor, critic, target, log_alpha)
losses, grad_abs = one_update(actor, critic, target, log_alpha, LR, GAMMA, TAU,
                              target_entropy, obs, nobs, img, nimg, act, rew, disc, noise,
                              record_grads=True)
hwc = lambda t: flat(t.permute(0, 2, 3, 1))  # the camera's byte order
out = {
    "torch": torch.__version__,
    "shapes": {"obs": OBS, "act": ACT, "hidden": HIDDEN, "batch": B, "height": H, "width": W},
    "hyper": {"gamma": GAMMA, "tau": TAU, "lr": LR, "target_entropy": target_entropy},
    "batch": {"obs": flat(obs), "act": flat(act), "rew": flat(rew), "disc": flat(disc),
              "next_obs": flat(nobs), "frames": hwc(img), "next_frames": hwc(nimg)},
    "noise": {"next": flat(noise[0]), "current": flat(noise[1])},
    "before": before,
    "losses": losses,
    "after": snapshot(actor, critic, target, log_alpha),
    # Where a gradient is numerically zero (the last convolution's bias, to which the
    # spatial softmax is invariant, is one), Adam's first step has an arbitrary sign in any
    # implementation; the test compares the other parameters.
    "grad_abs": grad_abs,
}


def short(v, digits=9):
    """Floats to 9 significant digits (all a float32 holds), to keep the file small."""
    if isinstance(v, float):
        return float(f"{v:.{digits}g}")
    if isinstance(v, (list, tuple)):
        return [short(x, digits) for x in v]
    if isinstance(v, dict):
        return {k: short(x, digits) for k, x in v.items()}
    return v


out["grad_abs"] = short(out["grad_abs"], 2)  # only compared against a threshold
(here / "sac_visual.json").write_text(json.dumps(short(out)) + "\n")
print("wrote", here / "sac_visual.json", file=sys.stderr)
