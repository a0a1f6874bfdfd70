"""What the golden scripts share: the PyTorch reference (torch_sac_reference.py beside
this file, a copy of the project's ../shared/bench/torch_sac_reference.py kept here so the
repository regenerates its own golden files: its networks, imported unchanged, and a copy
of its `update`,
which is a closure inside its main), with the Gaussian noise injected, and the JSON layout
armrl's golden tests read."""
import importlib.util, pathlib
import torch
import torch.nn.functional as F

here = pathlib.Path(__file__).resolve().parent
_path = here / "torch_sac_reference.py"
_spec = importlib.util.spec_from_file_location("ref", _path)
ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ref)


def mlp_layers(seq):
    """[(weight [out, in], bias [out])] of an nn.Sequential of Linear/ReLU."""
    return [(m.weight.detach().tolist(), m.bias.detach().tolist())
            for m in seq if isinstance(m, torch.nn.Linear)]


def conv_layers(enc):
    """[(weight [C_out, C_in, k, k] flattened, bias)] of an encoder's convolutions."""
    return [(m.weight.detach().flatten().tolist(), m.bias.detach().tolist())
            for m in enc.convs if isinstance(m, torch.nn.Conv2d)]


def grads(m):
    """|gradient| of every parameter of `m`, in the snapshot's layout (weights, biases)."""
    g = lambda t: t.grad.detach().abs().flatten().tolist()
    if isinstance(m, ref.Encoder):
        return [(g(c.weight), g(c.bias)) for c in m.convs if isinstance(c, torch.nn.Conv2d)]
    return [(l.weight.grad.detach().abs().tolist(), g(l.bias))
            for l in m if isinstance(l, torch.nn.Linear)]


def snapshot(actor, critic, target, log_alpha):
    """Every parameter, encoders included when the networks have them."""
    out = {
        "actor": mlp_layers(actor.net),
        "q1": mlp_layers(critic.q1), "q2": mlp_layers(critic.q2),
        "target_q1": mlp_layers(target.q1), "target_q2": mlp_layers(target.q2),
        "log_alpha": log_alpha.item(),
    }
    if actor.encoder is not None:
        out["actor_encoder"] = conv_layers(actor.encoder)
        out["critic_encoder"] = conv_layers(critic.encoder)
        out["target_encoder"] = conv_layers(target.encoder)
    return out


def one_update(actor, critic, target, log_alpha, lr, gamma, tau, target_entropy,
               obs, nobs, img, nimg, act, rew, disc, noise, record_grads=False):
    """The reference's update, as written there, with ε given (a' first, then a~) and its
    losses kept; with `record_grads`, also |gradient| of the critics' and the policy's
    parameters (with their encoders) before their Adam steps."""
    oa = torch.optim.Adam(actor.parameters(), lr=lr)
    oc = torch.optim.Adam(critic.parameters(), lr=lr)
    oal = torch.optim.Adam([log_alpha], lr=lr)
    queue = list(noise)
    randn_like = torch.randn_like
    torch.randn_like = lambda t: queue.pop(0)
    recorded = {}

    alpha = log_alpha.exp().detach()
    with torch.no_grad():
        na, nlogp = actor(nobs, nimg)
        tq1, tq2 = target(nobs, nimg, na)
        y = rew + gamma * disc * (torch.min(tq1, tq2) - alpha * nlogp)
    q1, q2 = critic(obs, img, act)
    lc = F.mse_loss(q1, y) + F.mse_loss(q2, y)
    oc.zero_grad(); lc.backward()
    if record_grads:
        recorded.update(critic_encoder=grads(critic.encoder), q1=grads(critic.q1),
                        q2=grads(critic.q2))
    oc.step()
    pa, logp = actor(obs, img)
    for p in critic.parameters():
        p.requires_grad_(False)
    pq1, pq2 = critic(obs, img, pa)
    for p in critic.parameters():
        p.requires_grad_(True)
    la = (alpha * logp - torch.min(pq1, pq2)).mean()
    oa.zero_grad(); la.backward()
    if record_grads:
        recorded.update(actor_encoder=grads(actor.encoder), actor=grads(actor.net))
    oa.step()
    lal = -(log_alpha * (logp.detach() + target_entropy)).mean()
    oal.zero_grad(); lal.backward(); oal.step()
    with torch.no_grad():
        for p, tp in zip(critic.parameters(), target.parameters()):
            tp.mul_(1 - tau).add_(tau * p)
    torch.randn_like = randn_like
    assert not queue, "the reference drew the noise it was given"

    losses = {"critic": lc.item(), "actor": la.item(),
              # The reference's L_alpha weights log alpha; armrl's (SAC eq. 18) weights
              # alpha = exp(log alpha). Both are given; their first Adam step is the same.
              "alpha_log_weighted": lal.item(),
              "alpha_exp_weighted": -(alpha * (logp.detach() + target_entropy)).mean().item(),
              "q1_mean": q1.mean().item(), "log_pi_mean": logp.mean().item()}
    return losses, recorded


def flat(t):
    return t.flatten().tolist()
