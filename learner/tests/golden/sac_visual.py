#!/usr/bin/env python3
"""Expected numbers for armrl's visual golden SAC test (learner/tests/golden.rs).

As sac_state.py, for the reference's visual networks (its Encoder, Actor and Critic, with
separate encoders for policy, critics and target critics) on 40x40 images, so the
published encoder's four convolutions still leave a 2x2 map. Writes sac_visual.json.

    .venv/bin/python learner/tests/golden/sac_visual.py
"""
import importlib.util, json, pathlib, sys
import torch
import torch.nn.functional as F

here = pathlib.Path(__file__).resolve().parent
ref_path = here.parents[2] / ".." / "shared" / "bench" / "torch_sac_reference.py"
spec = importlib.util.spec_from_file_location("ref", ref_path)
ref = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ref)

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
oa = torch.optim.Adam(actor.parameters(), lr=LR)
oc = torch.optim.Adam(critic.parameters(), lr=LR)
oal = torch.optim.Adam([log_alpha], lr=LR)
target_entropy = -float(ACT)

obs, nobs = torch.randn(B, OBS), torch.randn(B, OBS)
img = torch.randint(0, 255, (B, 3, H, W), dtype=torch.uint8)
nimg = torch.randint(0, 255, (B, 3, H, W), dtype=torch.uint8)
act = torch.rand(B, ACT) * 2 - 1
rew = torch.randn(B, 1)
disc = torch.ones(B, 1)
noise = [torch.randn(B, ACT), torch.randn(B, ACT)]


def mlp_layers(seq):
    return [(m.weight.detach().tolist(), m.bias.detach().tolist())
            for m in seq if isinstance(m, torch.nn.Linear)]


def conv_layers(enc):
    return [(m.weight.detach().flatten().tolist(), m.bias.detach().tolist())
            for m in enc.convs if isinstance(m, torch.nn.Conv2d)]


def grads(m):
    """|gradient| of every parameter of `m`, in the snapshot's layout (weights, biases)."""
    g = lambda t: t.grad.detach().abs().flatten().tolist()
    if isinstance(m, ref.Encoder):
        return [(g(c.weight), g(c.bias)) for c in m.convs if isinstance(c, torch.nn.Conv2d)]
    return [(l.weight.grad.detach().abs().tolist(), g(l.bias))
            for l in m if isinstance(l, torch.nn.Linear)]


def snapshot():
    return {
        "actor": mlp_layers(actor.net), "actor_encoder": conv_layers(enc_a),
        "q1": mlp_layers(critic.q1), "q2": mlp_layers(critic.q2),
        "critic_encoder": conv_layers(enc_c),
        "target_q1": mlp_layers(target.q1), "target_q2": mlp_layers(target.q2),
        "target_encoder": conv_layers(enc_t),
        "log_alpha": log_alpha.item(),
    }


before = snapshot()
queue = list(noise)
torch.randn_like = lambda t: queue.pop(0)

alpha = log_alpha.exp().detach()
with torch.no_grad():
    na, nlogp = actor(nobs, nimg)
    tq1, tq2 = target(nobs, nimg, na)
    y = rew + GAMMA * disc * (torch.min(tq1, tq2) - alpha * nlogp)
q1, q2 = critic(obs, img, act)
lc = F.mse_loss(q1, y) + F.mse_loss(q2, y)
oc.zero_grad(); lc.backward()
critic_grads = {"critic_encoder": grads(enc_c), "q1": grads(critic.q1), "q2": grads(critic.q2)}
oc.step()
pa, logp = actor(obs, img)
for p in critic.parameters():
    p.requires_grad_(False)
pq1, pq2 = critic(obs, img, pa)
for p in critic.parameters():
    p.requires_grad_(True)
la = (alpha * logp - torch.min(pq1, pq2)).mean()
oa.zero_grad(); la.backward()
actor_grads = {"actor_encoder": grads(enc_a), "actor": grads(actor.net)}
oa.step()
lal = -(log_alpha * (logp.detach() + target_entropy)).mean()
oal.zero_grad(); lal.backward(); oal.step()
with torch.no_grad():
    for p, tp in zip(critic.parameters(), target.parameters()):
        tp.mul_(1 - TAU).add_(TAU * p)
assert not queue

hwc = lambda t: t.permute(0, 2, 3, 1).flatten().tolist()  # the camera's byte order
out = {
    "torch": torch.__version__,
    "shapes": {"obs": OBS, "act": ACT, "hidden": HIDDEN, "batch": B, "height": H, "width": W},
    "hyper": {"gamma": GAMMA, "tau": TAU, "lr": LR, "target_entropy": target_entropy},
    "batch": {"obs": obs.flatten().tolist(), "act": act.flatten().tolist(),
              "rew": rew.flatten().tolist(), "disc": disc.flatten().tolist(),
              "next_obs": nobs.flatten().tolist(), "frames": hwc(img), "next_frames": hwc(nimg)},
    "noise": {"next": noise[0].flatten().tolist(), "current": noise[1].flatten().tolist()},
    "before": before,
    "losses": {"critic": lc.item(), "actor": la.item(),
               "alpha_exp_weighted": -(alpha * (logp.detach() + target_entropy)).mean().item(),
               "q1_mean": q1.mean().item(), "log_pi_mean": logp.mean().item()},
    "after": snapshot(),
    # Where a gradient is numerically zero (the last convolution's bias, to which the
    # spatial softmax is invariant, is one), Adam's first step has an arbitrary sign in any
    # implementation; the test compares the other parameters.
    "grad_abs": {**critic_grads, **actor_grads},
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
