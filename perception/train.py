"""Retrain the shape/material classifier from scratch on freshly rendered scenes.

Run::

    python -m adaptarm.perception.train --out perception/weights/classifier.pt --seed 0

It renders ``--scenes`` random scenes (seeds ``TRAIN_SEED_BASE + i``, two light conditions
each, in ``--workers`` processes), runs the detector on them, labels each detection with the
simulator's segmentation, trains :class:`~adaptarm.perception.classifier.ObjectNet` with
augmentation (quarter turns and flips of the crop, colour gain, noise), fits a softmax
temperature per head on the last 10 % of the scenes (held out from the fit), and saves the
weights with the configuration and validation accuracy next to them. The defaults take about
15-20 minutes on 2 CPU cores; the held-out benchmark (``benchmarks/perception.py``) uses seeds
from ``EVAL_SEED_BASE`` on, which training never sees.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from adaptarm.perception.classifier import Classifier, ObjectNet
from adaptarm.perception.dataset import (
    MATERIAL_CLASSES,
    SHAPE_CLASSES,
    TRAIN_SEED_BASE,
    Examples,
    render_examples,
)


@dataclass(frozen=True, kw_only=True)
class TrainConfig:
    """Training hyperparameters (scene generation is in :mod:`adaptarm.perception.dataset`).

    Attributes:
        scenes: Random scenes rendered.
        views: Light conditions rendered per scene.
        epochs: Passes over the training crops.
        batch: Batch size.
        lr: Peak learning rate of Adam (cosine decay) [-].
        weight_decay: AdamW weight decay [-].
        width: Channels of the first conv block.
        seed: Seed of the network's initialisation and the batch order.
        val_fraction: Share of scenes held out for validation and temperature fitting.
    """

    scenes: int = 1400
    views: int = 2
    epochs: int = 20
    batch: int = 128
    lr: float = 3e-3
    weight_decay: float = 1e-4
    width: int = 16
    seed: int = 0
    val_fraction: float = 0.1


def _render(args: tuple[int, int]) -> Examples:
    torch.set_num_threads(1)
    seed, views = args
    return render_examples(seed, views=views)


def render_dataset(cfg: TrainConfig, workers: int, log: bool = True) -> Examples:
    """Render the training scenes in ``workers`` processes."""
    seeds = [(TRAIN_SEED_BASE + i, cfg.views) for i in range(cfg.scenes)]
    parts: list[Examples] = []
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")  # a fresh OpenGL context per process
    with ctx.Pool(workers) as pool:
        for i, part in enumerate(pool.imap(_render, seeds, chunksize=8)):
            parts.append(part)
            if log and (i + 1) % 100 == 0:
                n = sum(len(p) for p in parts)
                print(
                    f"rendered {i + 1}/{cfg.scenes} scenes, {n} crops, "
                    f"{time.perf_counter() - t0:.0f} s",
                    flush=True,
                )
    return Examples.concat(parts)


def _augment(x: torch.Tensor, s: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    k = int(torch.randint(0, 4, (1,), generator=gen))
    x = torch.rot90(x, k, dims=(2, 3))
    if torch.rand(1, generator=gen) < 0.5:
        x = torch.flip(x, dims=(3,))
    gain = 1.0 + 0.08 * (2 * torch.rand(x.shape[0], 3, 1, 1, generator=gen) - 1)
    rgb = x[:, :3] * gain + 0.01 * torch.randn(x[:, :3].shape, generator=gen)
    return torch.cat([rgb.clamp(0, 2), x[:, 3:]], dim=1)


def _fit_temperature(logits: torch.Tensor, labels: torch.Tensor) -> float:
    """The softmax temperature in [0.5, 5] that minimises the validation NLL (grid search)."""
    best, best_t = float("inf"), 1.0
    for t in np.linspace(0.5, 5.0, 46):
        nll = float(nn.functional.cross_entropy(logits / float(t), labels))
        if nll < best:
            best, best_t = nll, float(t)
    return best_t


def train(data: Examples, cfg: TrainConfig, log: bool = True) -> tuple[Classifier, dict]:
    """Train the classifier on ``data``; return it and its validation metrics."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    scenes = np.unique(data.scene)
    n_val = max(1, round(cfg.val_fraction * len(scenes)))
    val_scenes = scenes[-n_val:]
    is_val = np.isin(data.scene, val_scenes)
    X = torch.as_tensor(data.crops)
    S = torch.as_tensor(data.scalars)
    Ys = torch.as_tensor(data.shape)
    Ym = torch.as_tensor(data.material)
    tr = torch.as_tensor(np.flatnonzero(~is_val))
    va = torch.as_tensor(np.flatnonzero(is_val))
    net = ObjectNet(len(SHAPE_CLASSES), len(MATERIAL_CLASSES), cfg.width)
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps = cfg.epochs * ((len(tr) + cfg.batch - 1) // cfg.batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=steps)
    loss_fn = nn.CrossEntropyLoss(label_smoothing=0.02)
    t0 = time.perf_counter()
    for epoch in range(cfg.epochs):
        net.train()
        perm = tr[torch.randperm(len(tr), generator=gen)]
        total = 0.0
        for i in range(0, len(perm), cfg.batch):
            b = perm[i : i + cfg.batch]
            x = _augment(X[b], S[b], gen)
            ls, lm = net(x, S[b])
            loss = loss_fn(ls, Ys[b]) + loss_fn(lm, Ym[b])
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            total += float(loss) * len(b)
        if log:
            acc = _evaluate(net, X[va], S[va], Ys[va], Ym[va])
            print(
                f"epoch {epoch + 1}/{cfg.epochs} loss {total / len(tr):.4f} "
                f"val shape {acc['shape_accuracy']:.4f} material {acc['material_accuracy']:.4f} "
                f"{time.perf_counter() - t0:.0f} s",
                flush=True,
            )
    net.eval()
    with torch.inference_mode():
        ls, lm = net(X[va], S[va])
    temperature = (_fit_temperature(ls, Ys[va]), _fit_temperature(lm, Ym[va]))
    metrics = _evaluate(net, X[va], S[va], Ys[va], Ym[va])
    metrics.update({"temperature": list(temperature), "train_crops": len(tr), "val_crops": len(va)})
    return Classifier(net, SHAPE_CLASSES, MATERIAL_CLASSES, temperature), metrics


def _evaluate(net: ObjectNet, X, S, Ys, Ym) -> dict:
    net.eval()
    with torch.inference_mode():
        ls, lm = net(X, S)
    net.train()
    return {
        "shape_accuracy": float((ls.argmax(1) == Ys).float().mean()),
        "material_accuracy": float((lm.argmax(1) == Ym).float().mean()),
    }


def main(argv: list[str] | None = None) -> int:
    """Command line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("perception/weights/classifier.pt"))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenes", type=int, default=TrainConfig.scenes)
    parser.add_argument("--epochs", type=int, default=TrainConfig.epochs)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="an .npz file to keep the rendered crops in (reused if present)",
    )
    args = parser.parse_args(argv)
    if args.scenes < 20 or args.epochs < 1 or args.workers < 1:
        print("error: need --scenes ≥ 20, --epochs ≥ 1 and --workers ≥ 1", file=sys.stderr)
        return 2
    cfg = TrainConfig(scenes=args.scenes, epochs=args.epochs, seed=args.seed)
    torch.set_num_threads(args.workers)
    t0 = time.perf_counter()
    if args.cache is not None and args.cache.is_file():
        with np.load(args.cache) as f:
            data = Examples(**{k: f[k] for k in ("crops", "scalars", "shape", "material", "scene")})
    else:
        data = render_dataset(cfg, args.workers)
        if args.cache is not None:
            np.savez_compressed(args.cache, **asdict(data))
    t_render = time.perf_counter() - t0
    print(f"{len(data)} crops from {cfg.scenes} scenes in {t_render:.0f} s", flush=True)
    clf, metrics = train(data, cfg)
    wall = time.perf_counter() - t0
    metrics.update({"render_s": t_render, "wall_s": wall, "config": asdict(cfg)})
    clf.save(
        args.out,
        extra={"train_config": json.dumps(asdict(cfg)), "val_metrics": json.dumps(metrics)},
    )
    args.out.with_suffix(".json").write_text(json.dumps(metrics, indent=2) + "\n")
    print(json.dumps(metrics, indent=2))
    print(f"saved {args.out} ({args.out.stat().st_size / 1e3:.0f} kB) in {wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
