"""Training the joint model (docs/joint.md, "Training") on multi-agent scene batches
(`smartrefine synth --agents 4-12`), and scoring weight files on them.

    python -m smartrefine_train.joint_train train --init ../weights/av2-lanes.safetensors \
        --train TRAIN.safetensors --val VAL.safetensors --out-dir runs/joint \
        --max-minutes 45 --export ../weights/av2-joint.safetensors
    python -m smartrefine_train.joint_train eval --scenes VAL.safetensors \
        --weights ../weights/av2-lanes.safetensors --weights ../weights/av2-joint.safetensors

Training starts from an official weight file: its parameters, and interaction blocks drawn fresh
with out_proj = 0, so that step 0 computes exactly the per-agent model. The loss is
`joint.joint_loss`: the official per-agent terms (with the smoothness term of our recipe) plus the
best world's Laplace NLL and score L1. Mini-batches hold whole scenes (`--batch-scenes`). AdamW with
the official weight-decay groups, cosine schedule over `--max-steps`, a time guard
(`--max-minutes`); validation every `--val-every` steps on the first `--val-scenes` scenes keeps
`best.pt` (lowest avgMinFDE) and `last.pt`, so an interrupted run still exports."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import torch

from .data import SceneBatch, load_scenes
from .export import _data_provenance, source_commit
from .joint import JointModel, joint_from_official, joint_loss, joint_metrics, save_joint
from .metrics import evaluate
from .train import atomic_save, cosine_schedule, parameter_groups
from .weights import load_model, read_safetensors


@torch.no_grad()
def score(model, scenes: SceneBatch, batch_scenes: int = 8, iterations: int | None = None) -> dict:
    """Per-agent and joint metrics of `model`'s output (fixed iterations) and of the proposals."""
    model.eval()
    trajs, logits = [], []
    for batch in scenes.minibatches(batch_scenes, shuffle=False):
        out = model(batch, iterations)
        trajs.append(out.trajs[-1])
        logits.append(out.logits[-1])
    traj = torch.cat(trajs)
    valid = scenes.valid_mask()
    return {"refined": {**evaluate(traj, scenes.gt, valid, logits=torch.cat(logits)), **joint_metrics(traj, scenes)},
            "backbone": {**evaluate(scenes.traj, scenes.gt, valid, prob=scenes.prob), **joint_metrics(scenes.traj, scenes)}}


def _line(m: dict) -> str:
    return (f"avgMinFDE {m['avg_min_fde']:.4f}, minFDE {m['min_fde']:.4f}, collisions {m['collision_rate']:.4f}, "
            f"smoothness {m['smoothness']:.4f}")


def train(args) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    official = load_model(args.init, dropout=0.0)
    model = joint_from_official(official, zero_interaction=True)
    train_scenes = load_scenes(args.train)
    val_scenes = load_scenes(args.val).select(range(args.val_scenes))
    optimizer = torch.optim.AdamW(parameter_groups(model, args.weight_decay), lr=args.lr)
    scheduler = cosine_schedule(optimizer, args.max_steps)
    generator = torch.Generator().manual_seed(args.seed)
    commit = source_commit()
    log_path = out_dir / "log.jsonl"
    log_path.write_text("")
    state = dict(step=0, seconds=0.0, best=None, sums={}, count=0)

    def checkpoint(path: Path, record: dict) -> None:
        atomic_save({"state_dict": model.state_dict(), "config": model.config.to_dict(), "record": record,
                     "args": vars(args), "commit": commit}, path)

    def validation_point() -> dict:
        metrics = score(model, val_scenes, iterations=None)
        record = {"step": state["step"], "seconds": state["seconds"], "lr": scheduler.get_last_lr()[0],
                  "train": {k: v / max(state["count"], 1) for k, v in state["sums"].items()}, "val": metrics}
        state.update(sums={}, count=0)
        with open(log_path, "a") as log:
            log.write(json.dumps(record) + "\n")
        print(f"step {record['step']} ({record['seconds'] / 60:.1f} min): train loss "
              f"{record['train'].get('total', float('nan')):.4f} (world NLL {record['train'].get('world_regression', float('nan')):.4f}, "
              f"agent NLL {record['train'].get('agent_regression', float('nan')):.4f}); val {_line(metrics['refined'])}",
              flush=True)
        checkpoint(out_dir / "last.pt", record)
        if state["best"] is None or metrics["refined"]["avg_min_fde"] < state["best"]["val"]["refined"]["avg_min_fde"]:
            state["best"] = record
            checkpoint(out_dir / "best.pt", record)
        return record

    validation_point()  # step 0: the per-agent model itself
    started = time.monotonic()
    done = False
    while not done:
        for batch in train_scenes.minibatches(args.batch_scenes, generator=generator):
            model.train()
            out = model(batch)
            loss = joint_loss(out, batch, world_weight=args.world_weight, smooth_weight=args.smooth_weight,
                              segments=model.config.segments, boundary_weight=args.boundary_weight)
            optimizer.zero_grad(set_to_none=True)
            loss.total.backward()
            optimizer.step()
            scheduler.step()
            state["step"] += 1
            state["count"] += 1
            for k, v in loss.items().items():
                state["sums"][k] = state["sums"].get(k, 0.0) + v
            state["seconds"] = time.monotonic() - started
            if state["step"] % args.log_every == 0:
                print(f"step {state['step']}/{args.max_steps} loss {float(loss.total.detach()):.4f} ({state['seconds']:.0f} s)", flush=True)
            if state["step"] >= args.max_steps or (args.max_minutes and state["seconds"] > args.max_minutes * 60):
                done = True
                break
            if state["step"] % args.val_every == 0:
                validation_point()
    last = validation_point()
    summary = {"best": state["best"], "last": last, "steps": state["step"], "seconds": state["seconds"],
               "stopped_by_time": state["step"] < args.max_steps}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if args.export:
        export(out_dir / "best.pt", args.export, command=args.command)
    return summary


def export(checkpoint: str | Path, out: str | Path, command: str = "") -> dict:
    """A training checkpoint as a joint weight file with its provenance."""
    payload = torch.load(checkpoint, map_location="cpu", weights_only=True)
    from .config import RefineConfig

    model = JointModel(RefineConfig(**payload["config"]))
    model.load_state_dict(payload["state_dict"])
    args, record = payload["args"], payload["record"]
    _, init_meta = read_safetensors(args["init"])
    meta = {"config": "av2" if model.config.future_steps == 60 else "argo1", "commit": payload["commit"],
            "trained": "true", "num_modes": str(model.config.num_modes), "init": Path(args["init"]).name,
            "init_commit": init_meta.get("commit", ""), "backbone": init_meta.get("backbone", "lanes"),
            "exported": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}
    meta.update(_data_provenance(args["train"], "train"))
    meta.update(_data_provenance(args["val"], "val"))
    hyper = {k: args[k] for k in ("batch_scenes", "lr", "weight_decay", "seed", "world_weight", "smooth_weight",
                                  "boundary_weight", "max_steps", "max_minutes", "val_scenes")}
    meta["training"] = json.dumps({**hyper, "step": record["step"], "seconds": round(record["seconds"], 1)})
    for group in ("refined", "backbone"):
        for key, value in record["val"][group].items():
            meta[f"val_{group}_{key}"] = str(value)
    if command or args.get("command"):
        meta["command"] = command or args["command"]
    save_joint(model, out, meta)
    return meta


def evaluate_files(args) -> None:
    torch.set_num_threads(args.threads)
    scenes = load_scenes(args.scenes)
    if args.limit:
        scenes = scenes.select(range(min(args.limit, scenes.scene_count)))
    results = {}
    for path in args.weights:
        model = load_model(path)
        metrics = score(model, scenes, iterations=args.iterations)
        results.setdefault("backbone", metrics["backbone"])
        results[Path(path).name] = metrics["refined"]
        if args.ablate and isinstance(model, JointModel):
            # The same weights without the interaction: what the fine-tuning alone gives.
            with torch.no_grad():
                for block in model.interact_encoder:
                    block.out_proj.weight.zero_()
            results[Path(path).name + " (out_proj = 0)"] = score(model, scenes, iterations=args.iterations)["refined"]
    print(f"{scenes.scene_count} scenes, {scenes.agents} agents ({args.scenes})")
    for name, m in results.items():
        print(f"  {name:44s} {_line(m)}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("train")
    t.add_argument("--init", required=True, help="official weight file to start from")
    t.add_argument("--train", required=True)
    t.add_argument("--val", required=True)
    t.add_argument("--out-dir", required=True)
    t.add_argument("--batch-scenes", type=int, default=4)
    t.add_argument("--lr", type=float, default=5e-4)
    t.add_argument("--weight-decay", type=float, default=1e-4)
    t.add_argument("--world-weight", type=float, default=1.0)
    t.add_argument("--smooth-weight", type=float, default=0.2)
    t.add_argument("--boundary-weight", type=float, default=10.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--max-steps", type=int, default=1000, help="the cosine schedule's length")
    t.add_argument("--max-minutes", type=float, default=0.0, help="time guard (0: none)")
    t.add_argument("--val-every", type=int, default=200)
    t.add_argument("--val-scenes", type=int, default=100)
    t.add_argument("--log-every", type=int, default=20)
    t.add_argument("--export", default=None)
    e = sub.add_parser("eval")
    e.add_argument("--scenes", required=True)
    e.add_argument("--weights", action="append", required=True)
    e.add_argument("--iterations", type=int, default=None)
    e.add_argument("--limit", type=int, default=0, help="only the first this many scenes")
    e.add_argument("--threads", type=int, default=1)
    e.add_argument("--json", default=None)
    e.add_argument("--ablate", action="store_true", help="also score each joint file with its interaction zeroed")
    x = sub.add_parser("export")
    x.add_argument("--checkpoint", required=True)
    x.add_argument("--out", required=True)
    x.add_argument("--command", default="")
    args = p.parse_args(argv)
    if args.what == "train":
        args.command = "python -m smartrefine_train.joint_train " + " ".join(shlex.quote(a) for a in argv)
        train(args)
    elif args.what == "eval":
        evaluate_files(args)
    else:
        print(json.dumps(export(args.checkpoint, args.out, args.command), indent=2))


if __name__ == "__main__":
    main()
