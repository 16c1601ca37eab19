"""Training one refinement model on scene-batch files with the official loss and schedule:
AdamW (weight decay on linear and GRU weights only), cosine annealing to zero over the run
(per step), batch 32, I = 5 iterations, dropout 0.1. Validates after every epoch, keeps the
checkpoint with the best validation minFDE, and can export it for the engine.

    python -m smartrefine_train.train --config argo1 --train TRAIN.safetensors \
        --val VAL.safetensors --out-dir runs/argo1 --epochs 8 --export weights/argo1-synth.safetensors
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch
import torch.nn as nn

from .config import RefineConfig
from .data import SceneBatch, load_scenes
from .losses import refinement_loss
from .metrics import evaluate
from .model import RefinementModel


def parameter_groups(model: nn.Module, weight_decay: float) -> list[dict]:
    """Weight decay on the weights of linear layers and the GRU; none on biases, layer norms,
    embeddings and the position embedding (the official grouping)."""
    decay, no_decay = [], []
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if isinstance(module, (nn.Linear, nn.GRU)) and name.startswith("weight"):
                decay.append(p)
            else:
                no_decay.append(p)
    return [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]


def cosine_schedule(optimizer, total_steps: int):
    total = max(1, total_steps)
    return torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, total) / total))
    )


def train_step(model, batch: SceneBatch, optimizer, scheduler=None) -> dict:
    model.train()
    out = model(batch)
    loss = refinement_loss(out, batch.gt, batch.valid_mask())
    optimizer.zero_grad(set_to_none=True)
    loss.total.backward()
    optimizer.step()
    if scheduler is not None:
        scheduler.step()
    return loss.items()


@torch.no_grad()
def validate(model, scenes: SceneBatch, batch_size: int = 64, iterations: int | None = None) -> dict:
    """Backbone and refined metrics plus the mean loss over `scenes`."""
    model.eval()
    trajs, logits, losses = [], [], []
    for batch in scenes.minibatches(batch_size, shuffle=False):
        out = model(batch, iterations)
        trajs.append(out.trajs[-1])
        logits.append(out.logits[-1])
        losses.append(refinement_loss(out, batch.gt, batch.valid_mask()).items()["total"] * batch.scenes)
    valid = scenes.valid_mask()
    refined = evaluate(torch.cat(trajs), scenes.gt, valid, logits=torch.cat(logits))
    backbone = evaluate(scenes.traj, scenes.gt, valid, prob=scenes.prob)
    return {"loss": sum(losses) / scenes.scenes, "refined": refined, "backbone": backbone}


def build_model(config_name: str, train_scenes: SceneBatch, iterations: int, dropout: float) -> RefinementModel:
    config = RefineConfig.preset(
        config_name,
        embed_dim=int(train_scenes.embed.shape[-1]),
        num_modes=train_scenes.modes,
        iterations=iterations,
        dropout=dropout,
    )
    if train_scenes.steps != config.future_steps:
        raise ValueError(f"config {config_name} has T = {config.future_steps}, the training data T = {train_scenes.steps}")
    return RefinementModel(config)


def require_gt(scenes: SceneBatch, what: str) -> None:
    if scenes.gt is None:
        raise ValueError(f"the {what} scenes have no ground truth (`gt`), so nothing can be learned or scored")


def run(args) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    train_scenes = load_scenes(args.train)
    val_scenes = load_scenes(args.val)
    require_gt(train_scenes, "training")
    require_gt(val_scenes, "validation")
    model = build_model(args.config, train_scenes, args.iterations, args.dropout)
    optimizer = torch.optim.AdamW(parameter_groups(model, args.weight_decay), lr=args.lr)
    steps_per_epoch = math.ceil(train_scenes.scenes / args.batch_size)
    total_steps = steps_per_epoch * args.epochs
    scheduler = cosine_schedule(optimizer, total_steps)
    generator = torch.Generator().manual_seed(args.seed)

    log_path = out_dir / "log.jsonl"
    log = open(log_path, "a")
    best = None
    started = time.monotonic()
    step = 0
    stopped_early = False
    for epoch in range(args.epochs):
        epoch_start = time.monotonic()
        sums, count = {}, 0
        for batch in train_scenes.minibatches(args.batch_size, generator=generator):
            parts = train_step(model, batch, optimizer, scheduler)
            step += 1
            count += 1
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            if args.log_every and step % args.log_every == 0:
                print(f"epoch {epoch} step {step}/{total_steps} loss {parts['total']:.4f} "
                      f"({time.monotonic() - started:.0f} s)", flush=True)
            if args.max_minutes and time.monotonic() - started > args.max_minutes * 60:
                stopped_early = True
                break
        train_seconds = time.monotonic() - epoch_start
        metrics = validate(model, val_scenes, iterations=None)
        record = {
            "epoch": epoch,
            "step": step,
            "lr": scheduler.get_last_lr()[0],
            "train": {k: v / max(count, 1) for k, v in sums.items()},
            "train_seconds": train_seconds,
            "steps_per_second": count / max(train_seconds, 1e-9),
            "val": metrics,
        }
        log.write(json.dumps(record) + "\n")
        log.flush()
        print(f"epoch {epoch}: train loss {record['train'].get('total', float('nan')):.4f}, "
              f"val minFDE {metrics['refined']['min_fde']:.4f} (backbone {metrics['backbone']['min_fde']:.4f}), "
              f"{record['steps_per_second']:.2f} steps/s", flush=True)
        if best is None or metrics["refined"]["min_fde"] < best["val"]["refined"]["min_fde"]:
            best = record
            save_checkpoint(out_dir / "best.pt", model, args, record)
        if stopped_early:
            print(f"stopped after {args.max_minutes} minutes, inside epoch {epoch}", flush=True)
            break
    save_checkpoint(out_dir / "last.pt", model, args, record)
    log.close()
    summary = {"best": best, "last": record, "stopped_early": stopped_early, "steps": step,
               "total_steps_planned": total_steps, "seconds": time.monotonic() - started}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if args.export:
        from .export import export_checkpoint

        export_checkpoint(out_dir / "best.pt", args.export, extra=dict(args.meta or []))
    return summary


def save_checkpoint(path: Path, model: RefinementModel, args, record: dict) -> None:
    payload = {
        "state_dict": model.state_dict(),
        "config": model.config.to_dict(),
        "config_name": args.config,
        "train_file": str(args.train),
        "val_file": str(args.val),
        "hyper": {k: getattr(args, k) for k in ("epochs", "batch_size", "lr", "weight_decay", "seed", "iterations", "dropout")},
        "record": record,
    }
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)


def parse_meta(text: str) -> tuple[str, str]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"--meta expects KEY=VALUE, got {text!r}")
    key, value = text.split("=", 1)
    return key, value


def arguments(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, choices=["argo1", "av2"], help="horizon preset (T, N)")
    p.add_argument("--train", required=True, help="training scene-batch safetensors")
    p.add_argument("--val", required=True, help="validation scene-batch safetensors")
    p.add_argument("--out-dir", required=True, help="where log.jsonl, best.pt, last.pt, summary.json go")
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=5e-4)
    p.add_argument("--weight-decay", type=float, default=1e-4)
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--dropout", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (at most 2 on this machine; 1 was quicker while other jobs ran)")
    p.add_argument("--max-minutes", type=float, default=0.0, help="stop training after this long (0: no limit)")
    p.add_argument("--log-every", type=int, default=50)
    p.add_argument("--export", default=None, help="write the best checkpoint as engine weights here")
    p.add_argument("--meta", type=parse_meta, action="append", help="extra KEY=VALUE metadata for the export")
    return p.parse_args(argv)


def main(argv=None) -> None:
    run(arguments(argv))


if __name__ == "__main__":
    main()
