"""Training of the GeoRay network on synthetic tiles (``georay train``, DESIGN.md §4.7).

L = λ_h L_h + λ_ray L_ray + λ_mono L_mono + λ_anc L_anc + λ_nll L_nll + λ_grad L_grad with the
seed's weights (1, 0.5, 0.2, 0.2, 0.1, 0.05):

- L_h: Huber (1 m) of the fused height H and of the refined multi-view height H_mv (deep
  supervision of the relief head), relative to the bracket centre, over truth pixels.
- L_ray: cross-entropy of π (Eq. dist) against the two-hot distribution of the truth height
  between its neighbouring hypotheses (pixels whose truth lies inside the bracket).

Gauge: H (and the datum level d) are supervised in the truth frame, the multi-view stream
(π, H_mv, σ_mv) in the RPC frame, h_rpc = h_truth + the tile's datum offset (scene.json), where
the images agree; bridging the two frames is the datum head's job (Eqs. datumhead, datumlevel).
- L_mono: L1 of the centred monocular relief H_mono against the median-centred truth.
- L_anc: L1 of the datum level d against the median truth (Eq. datumlevel).
- L_nll: Gaussian NLL of (H, σ), (H_mv, σ_mv) and (H_mono, σ_mono), means detached (σ only).
- L_grad: L1 of the finite-difference height gradients of H against the truth's.

Monitored identities (seed Sec. III-D), on one sample every ``monitor_every`` steps, with a
fresh shift δ ~ U(−7, 7) m of every RPC height offset and the bracket:
C_trk = mean |H(δ) − H − δ| (m) and C_inv = max |Δ| over the shift-invariant quantities
(geometry tokens, z_inv, monocular relief). Both must be ~0 to float precision.

Optimiser: AdamW, linear warm-up then cosine decay to ``min_lr_ratio``·lr. Checkpoints every
``checkpoint_every`` steps: ``checkpoints/step_N.safetensors`` (model + config) and
``step_N.state.pt`` (optimiser, scheduler, step, random states; read with weights_only), with
``latest.json`` pointing at the newest; ``--resume`` continues from it. Logs: JSON lines in
``train_log.jsonl``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from georay.errors import BadInput
from georay.training.losses import LOSS_NAMES, SEED_LOSS_WEIGHTS, compute_losses

__all__ = ["LOSS_NAMES", "SEED_LOSS_WEIGHTS", "TRAIN_STAGES", "TrainConfig", "compute_losses", "train"]

TRAIN_STAGES = ("full", "mono")


@dataclass
class TrainConfig:
    """A training run, loaded from JSON (``georay train --config``).

    Attributes:
        data: tile folders, or folders of tile folders (``georay synth-dataset`` output).
        out_dir: where checkpoints and logs go (``--out`` overrides).
        steps, batch_size: optimiser steps and samples per step.
        lr, weight_decay, warmup_steps, min_lr_ratio, grad_clip: AdamW and its schedule.
        log_every, monitor_every, checkpoint_every, keep_checkpoints: bookkeeping cadence.
        seed: random seed (model init, sampling).
        device: ``auto`` | ``cpu`` | ``cuda``.
        threads: torch CPU threads (0 = torch's default).
        sampler: :class:`georay.training.tiles.SamplerConfig` fields (crops, views, δ-shift, bracket).
        loss_weights: λ of the six losses (default: the seed's).
        model: :class:`georay.model.config.ModelConfig` fields.
        init: optional model file (safetensors, the same weights layout as ``model``; its search
            — ``cascade`` — and default modes may differ) whose weights start
            the run — fine-tuning with a fresh optimiser and schedule; ignored by ``--resume``.
        init_fresh: parts of the model (``"mono"``, …: top-level names of ``model``) that start
            from a fresh initialisation instead of ``init``'s weights, and whose layout may differ
            from ``init``'s (a monocular branch of another size).
        stage: ``"full"`` (every loss, every weight) or ``"mono"`` (the monocular branch alone on
            ``mono_crop_px`` reference crops, everything else frozen: :mod:`georay.training.mono`,
            with its shape and scale terms weighted ``mono_shape_weight``, ``mono_scale_weight``).
    """

    data: list[str] = field(default_factory=list)
    out_dir: str = "runs/georay"
    steps: int = 1000
    batch_size: int = 4
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    min_lr_ratio: float = 0.05
    grad_clip: float = 1.0
    log_every: int = 10
    monitor_every: int = 100
    checkpoint_every: int = 500
    keep_checkpoints: int = 3
    seed: int = 0
    device: str = "auto"
    threads: int = 0
    sampler: dict[str, Any] = field(default_factory=dict)
    loss_weights: dict[str, float] = field(default_factory=lambda: dict(SEED_LOSS_WEIGHTS))
    model: dict[str, Any] = field(default_factory=dict)
    init: str | None = None
    init_fresh: list[str] = field(default_factory=list)
    stage: str = "full"
    mono_crop_px: int = 160
    mono_shape_weight: float = 0.0
    mono_scale_weight: float = 0.0

    @classmethod
    def from_file(cls, path: str | Path) -> TrainConfig:
        path = Path(path)
        try:
            raw = json.loads(path.read_text())
        except OSError:
            raise BadInput(f"{path}: training configuration not found") from None
        except json.JSONDecodeError as exc:
            raise BadInput(f"{path}: not valid JSON ({exc})") from None
        return cls.from_dict(raw, where=str(path))

    @classmethod
    def from_dict(cls, raw: dict, where: str = "training configuration") -> TrainConfig:
        from georay.model.config import build_dataclass
        from georay.training.tiles import SamplerConfig

        if isinstance(raw, dict):
            raw = {k: v for k, v in raw.items() if not k.startswith("_")}  # "_comment" keys
        cfg = build_dataclass(cls, raw, where)
        weights = dict(SEED_LOSS_WEIGHTS)
        bad = sorted(set(cfg.loss_weights) - set(LOSS_NAMES))
        if bad:
            raise BadInput(f"{where}: unknown loss(es) {bad}; the losses are {list(LOSS_NAMES)}")
        weights.update(cfg.loss_weights)
        cfg.loss_weights = weights
        build_dataclass(SamplerConfig, cfg.sampler, f"{where}: sampler")
        if cfg.steps < 1 or cfg.batch_size < 1:
            raise BadInput(f"{where}: steps and batch_size must be positive")
        if cfg.stage not in TRAIN_STAGES:
            raise BadInput(f"{where}: stage must be one of {list(TRAIN_STAGES)}, not {cfg.stage!r}")
        if cfg.stage == "mono" and not cfg.init:
            raise BadInput(f"{where}: stage 'mono' trains the monocular branch alone and freezes the rest: give the "
                           "trained model it goes on from as init")
        if cfg.init_fresh and not cfg.init:
            raise BadInput(f"{where}: init_fresh {cfg.init_fresh} needs an init model")
        return cfg


def monitor_identities(model, spec, num_hypotheses: int, stride: int, device, delta_m: float) -> dict[str, float]:
    """C_trk (m) and C_inv of one sample under a vertical shift δ of every RPC and the bracket."""
    import torch

    from georay.training.tiles import build_sample

    was = model.training
    model.eval()
    try:
        with torch.no_grad():
            a = {k: v.to(device) for k, v in build_sample(spec, num_hypotheses, stride).items()}
            b = {k: v.to(device) for k, v in build_sample(spec, num_hypotheses, stride, delta_m=delta_m).items()}
            oa, ob = model(a), model(b)
    finally:
        model.train(was)
    c_trk = float((ob["height_m"] - oa["height_m"] - delta_m).abs().mean())
    c_inv = max(float((ob[k] - oa[k]).abs().max()) for k in ("geometry_token", "z_inv", "h_mono_m"))
    return {"C_trk_m": c_trk, "C_inv": c_inv, "monitor_delta_m": delta_m}


# ----------------------------------------------------------------------------------- loop
def lr_factor(step: int, warmup: int, total: int, min_ratio: float) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to ``min_ratio`` at ``total``."""
    if step < warmup:
        return (step + 1) / warmup
    p = min(1.0, (step - warmup) / max(1, total - warmup))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * p))


def _latest(out_dir: Path) -> dict | None:
    f = out_dir / "latest.json"
    return json.loads(f.read_text()) if f.is_file() else None


def train(cfg: TrainConfig, reporter=None, resume: bool = False) -> dict:
    """Run (or resume) a training run; returns the outputs of ``georay train``."""
    import torch

    from georay.model import GeoRayModel, ModelConfig, resolve_device, save_model
    from georay.training.tiles import find_tiles, load_tile

    out_dir = Path(cfg.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "checkpoints").mkdir(exist_ok=True)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = resolve_device(cfg.device)
    log = reporter.log if reporter is not None else (lambda *a, **k: None)
    model_cfg = ModelConfig.from_dict(cfg.model)
    paths = find_tiles(cfg.data)
    tiles = [load_tile(p) for p in paths]
    log(f"training on {len(tiles)} tiles, device {device}")
    torch.manual_seed(cfg.seed)
    model = GeoRayModel(model_cfg).to(device)
    if cfg.stage == "mono":
        from georay.training.mono import freeze_all_but_mono

        freeze_all_but_mono(model)
    params = [p for p in model.parameters() if p.requires_grad]
    n_params = sum(p.numel() for p in params)
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: lr_factor(s, cfg.warmup_steps, cfg.steps, cfg.min_lr_ratio))
    stride = model_cfg.backbone.stride
    sampler, next_batch, loss_fn = _stage(cfg, tiles, model_cfg, device)
    start = 0
    if cfg.init and not resume:
        _load_same_model(model, cfg.init, model_cfg, f"init model {cfg.init} has another model configuration "
                         "than this run's 'model': copy its configuration (the .config.json beside it) into the "
                         "training configuration", fresh=cfg.init_fresh)
        log(f"weights initialised from {cfg.init}" + (f" (fresh: {', '.join(cfg.init_fresh)})" if cfg.init_fresh
                                                        else ""))
    if resume:
        start = _resume(model, opt, sched, sampler, out_dir, model_cfg, device)
        log(f"resumed from step {start}")
    model.train()
    log_path = out_dir / "train_log.jsonl"
    mon_rng = np.random.default_rng(cfg.seed + 1 + start)
    last, times, skipped, in_a_row = {}, [], 0, 0
    with open(log_path, "a") as log_file:
        for step in range(start, cfg.steps):
            t0 = time.perf_counter()
            batch, specs = next_batch()
            losses, gnorm, applied = _optimiser_step(model, opt, sched, params, loss_fn(model, batch), cfg)
            skipped, in_a_row = skipped + (not applied), 0 if applied else in_a_row + 1
            if in_a_row >= MAX_SKIPPED_IN_A_ROW:
                raise RuntimeError(f"training diverged at step {step + 1}: {in_a_row} batches in a row with a "
                                   f"non-finite loss or gradient (loss {float(losses['total'])})")
            if not applied:
                log(f"step {step + 1}: non-finite loss or gradient, batch skipped ({skipped} so far)", "warning")
            times.append(time.perf_counter() - t0)
            done = step + 1
            if done % cfg.log_every == 0 or done == cfg.steps or done % cfg.monitor_every == 0:
                rec = _log_record(done, opt.param_groups[0]["lr"], gnorm, times[-cfg.log_every:], losses)
                rec["skipped_batches"] = skipped
                if cfg.stage == "full" and (done % cfg.monitor_every == 0 or done == cfg.steps):
                    rec.update(monitor_identities(model, specs[0], sampler.hypotheses(specs[0]), stride, device,
                                                  float(mon_rng.uniform(-7, 7))))
                log_file.write(json.dumps(rec) + "\n")
                log_file.flush()
                last = rec
                log(f"step {done}/{cfg.steps} loss {rec['loss_total']:.4f} mae {rec['mae_m']:.3f} m"
                    + (f" C_trk {rec['C_trk_m']:.2e} m C_inv {rec['C_inv']:.2e}" if "C_trk_m" in rec else ""))
            if done % cfg.checkpoint_every == 0 or done == cfg.steps:
                _save(model, opt, sched, sampler, done, out_dir, cfg, n_params)
            if reporter is not None:
                reporter.progress(done / cfg.steps, "training")
    final = out_dir / "model.safetensors"
    save_model(model, final, {"steps": cfg.steps, "trainable_parameters": n_params})
    return {"model": str(final), "steps": cfg.steps, "log": str(log_path), "trainable_parameters": n_params,
            "mean_step_time_s": float(np.mean(times)) if times else None, "last": last, "device": str(device)}


def _stage(cfg: TrainConfig, tiles, model_cfg, device):
    """(sampler, next_batch() → (batch on ``device``, sample specs or None), loss_fn(model, batch))."""
    from georay.model import collate
    from georay.training.tiles import SamplerConfig, TileSampler, build_sample

    k, stride = model_cfg.num_hypotheses, model_cfg.backbone.stride
    if cfg.stage == "mono":
        from georay.training.mono import MonoSampler, mono_losses

        sampler = MonoSampler(tiles, cfg.mono_crop_px, stride, SamplerConfig(**cfg.sampler).min_valid_fraction,
                              seed=cfg.seed)
        return (sampler, lambda: ({key: v.to(device) for key, v in sampler.batch(cfg.batch_size).items()}, None),
                lambda model, batch: mono_losses(model, batch, cfg.loss_weights, cfg.mono_shape_weight,
                                                 cfg.mono_scale_weight))
    sampler = TileSampler(tiles, SamplerConfig(**cfg.sampler), k, stride, seed=cfg.seed, cascade=model_cfg.cascade)

    def next_batch():
        specs = sampler.batch_specs(cfg.batch_size, sampler.draw_views())
        samples = [build_sample(s, sampler.hypotheses(s), stride) for s in specs]
        return {key: v.to(device) for key, v in collate(samples).items()}, specs

    return sampler, next_batch, lambda model, batch: compute_losses(model(batch), batch, cfg.loss_weights)


def _load_same_model(model, path, model_cfg, mismatch: str, fresh: list[str] = ()) -> None:
    """Load a model file's weights into ``model``; :class:`BadInput` ``mismatch`` if its configuration
    differs. The parts named in ``fresh`` keep ``model``'s own initialisation, whatever their layout."""
    from georay.model.checkpoint import load_weights, read_checkpoint

    saved_cfg, tensors, _ = read_checkpoint(path)
    saved, ours = saved_cfg.weights_layout(), model_cfg.weights_layout()
    parts = {n.split(".")[0] for n in model.state_dict()}
    if set(fresh) - parts:
        raise BadInput(f"init_fresh {sorted(set(fresh) - parts)}: not parts of the model (they are {sorted(parts)})")
    for part in fresh:
        saved.pop(part, None)
        ours.pop(part, None)
    if saved != ours:
        raise BadInput(mismatch)
    prefixes = tuple(f"{part}." for part in fresh)
    if prefixes:
        tensors = {n: t for n, t in tensors.items() if not n.startswith(prefixes)}
        tensors.update({n: t for n, t in model.state_dict().items() if n.startswith(prefixes)})
    load_weights(model, tensors, path)


def _resume(model, opt, sched, sampler, out_dir: Path, model_cfg, device) -> int:
    """Restore model, optimiser, scheduler and random states from ``latest.json``; the step reached."""
    import torch

    latest = _latest(out_dir)
    if latest is None:
        raise BadInput(f"--resume: no checkpoint in {out_dir} (no latest.json)")
    _load_same_model(model, latest["model"], model_cfg,
                     f"--resume: the checkpoint in {out_dir} was trained with another model configuration")
    state = torch.load(latest["state"], map_location=device, weights_only=True)
    opt.load_state_dict(state["optimizer"])
    sched.load_state_dict(state["scheduler"])
    torch.set_rng_state(state["torch_rng"])
    sampler.rng.bit_generator.state = json.loads(state["sampler_rng"])
    return int(state["step"])


MAX_SKIPPED_IN_A_ROW = 8  # batches in a row with a non-finite loss or gradient before a run counts as diverged


def _optimiser_step(model, opt, sched, params, losses: dict, cfg: TrainConfig):
    """Backward of the losses' ``total``, clipped AdamW step; returns (losses, gradient norm before
    clipping, applied).

    A batch whose loss or gradient is not finite changes no weight (one bad gradient would make
    every weight NaN): ``applied`` is then False, and the schedule still moves on.
    """
    import torch

    opt.zero_grad(set_to_none=True)
    applied = bool(torch.isfinite(losses["total"]))
    gnorm = float("nan")
    if applied:
        losses["total"].backward()
        gnorm = float(torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip))
        applied = math.isfinite(gnorm)
    if applied:
        opt.step()
    else:
        opt.zero_grad(set_to_none=True)
    sched.step()
    return losses, gnorm, applied


def _log_record(done: int, lr: float, gnorm: float, recent_times: list[float], losses: dict) -> dict:
    """The train_log.jsonl line of step ``done``: learning rate, gradient norm, step time (s), losses."""
    rec = {"step": done, "lr": lr, "grad_norm": gnorm, "step_time_s": float(np.mean(recent_times))}
    rec.update({f"loss_{name}": float(v.detach()) for name, v in losses.items() if name not in ("total", "mae_m")})
    rec["loss_total"] = float(losses["total"].detach())
    rec["mae_m"] = float(losses["mae_m"])
    return rec


def _save(model, opt, sched, sampler, step, out_dir: Path, cfg: TrainConfig, n_params: int) -> None:
    import torch

    from georay.model import save_model

    ck = out_dir / "checkpoints"
    mpath = ck / f"step_{step:07d}.safetensors"
    spath = ck / f"step_{step:07d}.state.pt"
    save_model(model, mpath, {"step": step, "trainable_parameters": n_params})
    tmp = spath.with_name(spath.name + ".partial")
    torch.save({"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "step": step,
                "torch_rng": torch.get_rng_state(), "sampler_rng": json.dumps(sampler.rng.bit_generator.state)}, tmp)
    tmp.replace(spath)
    latest = out_dir / "latest.json"
    tmp = latest.with_name("latest.json.partial")
    tmp.write_text(json.dumps({"step": step, "model": str(mpath), "state": str(spath)}))
    tmp.replace(latest)
    for old in sorted(ck.glob("step_*.safetensors"))[:-cfg.keep_checkpoints]:
        old.unlink()
        Path(str(old).replace(".safetensors", ".state.pt")).unlink(missing_ok=True)
