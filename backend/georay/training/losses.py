"""The six losses of the full training stage (module docstring of :mod:`georay.training.train`)."""

from __future__ import annotations

LOSS_NAMES = ("h", "ray", "mono", "anc", "nll", "grad")
SEED_LOSS_WEIGHTS = {"h": 1.0, "ray": 0.5, "mono": 0.2, "anc": 0.2, "nll": 0.1, "grad": 0.05}


def _huber(x, delta=1.0):
    a = x.abs()
    return (a.clamp(max=delta) * (a - 0.5 * a.clamp(max=delta)))  # 0.5x² inside, linear outside


def gaussian_nll(mu, sigma, target):
    """Per pixel: the Gaussian negative log-likelihood of ``target`` under N(μ, σ²), μ detached (σ learns to
    cover the error; the heights learn from their own losses), up to a constant."""
    import torch

    return 0.5 * ((mu.detach() - target) / sigma).square() + torch.log(sigma)


def compute_losses(out: dict, batch: dict, weights: dict[str, float]) -> dict:
    """The six losses and their weighted sum (tensor ``total``); see :mod:`georay.training.train`."""
    import torch

    from georay.model.batch import ray_offsets
    from georay.model.network import masked_median

    t, m = batch["target_rel_m"], batch["target_valid"]
    mf = m.float()
    n = mf.sum().clamp_min(1.0)

    def mean(x):
        return (x * mf).sum() / n

    t_rpc = t + batch["datum_offset_m"][:, None, None] if "datum_offset_m" in batch else t
    losses = {"h": 0.5 * (mean(_huber(out["height_rel_m"] - t)) + mean(_huber(out["h_mv_rel_m"] - t_rpc)))}
    off, step = ray_offsets(batch), batch["step_m"]
    k = off.shape[1]
    u = (t_rpc - off[:, 0]) / step[:, None, None]  # fractional hypothesis index of the truth
    inside = m & (u >= 0) & (u <= k - 1)
    lo = u.clamp(0, k - 1).floor().long().clamp(max=k - 2)
    frac = (u.clamp(0, k - 1) - lo).clamp(0, 1)
    logp = out["logits"].log_softmax(dim=1)
    ce = -((1 - frac) * logp.gather(1, lo[:, None])[:, 0] + frac * logp.gather(1, (lo + 1)[:, None])[:, 0])
    losses["ray"] = (ce * inside).sum() / inside.sum().clamp_min(1)
    med_t = masked_median(t, m)
    t_c = t - med_t[:, None, None]
    losses["mono"] = mean((out["h_mono_m"] - t_c).abs())
    losses["anc"] = (out["datum_rel_m"] - med_t).abs().mean()

    def nll(mu, sigma, target):
        return mean(gaussian_nll(mu, sigma, target))

    losses["nll"] = (nll(out["height_rel_m"], out["sigma_m"], t) + nll(out["h_mv_rel_m"], out["sigma_mv_m"], t_rpc)
                     + nll(out["h_mono_m"], out["sigma_mono_m"], t_c)) / 3
    h = out["height_rel_m"]
    gx = (m[..., 1:] & m[..., :-1]).float()
    gy = (m[:, 1:] & m[:, :-1]).float()
    ex = ((h[..., 1:] - h[..., :-1]) - (t[..., 1:] - t[..., :-1])).abs()
    ey = ((h[:, 1:] - h[:, :-1]) - (t[:, 1:] - t[:, :-1])).abs()
    losses["grad"] = 0.5 * ((ex * gx).sum() / gx.sum().clamp_min(1) + (ey * gy).sum() / gy.sum().clamp_min(1))
    losses["total"] = sum(weights[name] * losses[name] for name in LOSS_NAMES)
    with torch.no_grad():
        losses["mae_m"] = mean((h - t).abs())
    return losses
