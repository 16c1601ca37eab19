"""Calibrating the quality-score head of shipped weights (issue 20): only `refine_score_decoder.*`
(the GRU and the score MLP) learns; every other tensor of the weight file is copied unchanged, so
the refined trajectories, scales and logits stay bit-identical and only the scores (and so the
schedule) change.

Three steps, each a sub-command:

    # the head's inputs once per scene set: the query states after 0..I iterations, every
    # state's per-mode errors, the official targets and the best-mode FDE of every state
    python -m smartrefine_train.calibrate features --weights W --scenes S.safetensors --out F.pt
    # train the head on the features of a training set, choose on a validation set's
    python -m smartrefine_train.calibrate fit --weights W --train F1.pt --val F3.pt \\
        --loss mse-all --out-dir runs/calib/argo1 --export NEW.safetensors
    # Algorithm 1 replayed on the features (skip, stop rule, budget) and the calibration numbers
    python -m smartrefine_train.calibrate report --weights NEW.safetensors --features F3.pt

The target keeps its official meaning, per scene and state i = 0..I:
clamp((d_max - d_i) / (d_max - d_min + 1e-6), 0, 1), d_i the summed L2 error of the best mode.
Losses (`--loss`): `l1` (the official one: the best mode's score, L1), `mse`, `bce` (the best
mode's score against the target), `mse-all`, `bce-all` (every mode's score against its state's
target, so that any reduction over modes reads the same quantity), `rank-all` (`mse-all` plus a
logistic loss on the sign of consecutive states' target differences), `diff`, `diff-all` (the
squared error of the scores plus that of their changes from state to state), `mixed`,
`mixed-all` (the official L1 on the backbone's state, the squared error on the later states).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import torch
import torch.nn.functional as F

from .data import load_scenes
from .losses import score_targets
from .metrics import probabilities, scene_errors
from .weights import load_model, read_safetensors

HEAD_PREFIX = "refine_score_decoder."
LOSSES = ("l1", "mse", "bce", "mse-all", "bce-all", "rank-all", "diff", "diff-all", "mixed", "mixed-all")
# A step that changes the best mode's error by at most this per valid step (m) "did not improve"
# (the demo's `iterations::TOLERANCE`).
TOLERANCE = 0.01


@torch.no_grad()
def features(weights: str, scenes_path: str, batch_size: int = 64) -> dict:
    model = load_model(weights)
    model.eval()
    scenes = load_scenes(scenes_path)
    keep = {n: [] for n in ("states", "errors", "target", "fde", "scores", "valid_steps", "counted")}
    for batch in scenes.minibatches(batch_size, shuffle=False):
        out = model(batch)
        s, k = batch.scenes, batch.modes
        keep["states"].append(torch.stack([x.reshape(k, s, -1).transpose(0, 1) for x in out.states], dim=1))
        valid = batch.valid_mask().bool()
        errors, target = score_targets(out.trajs, batch.gt, valid)
        keep["errors"].append(torch.stack(errors, dim=1))  # [S, I + 1, K]
        keep["target"].append(target.transpose(0, 1))  # [S, I + 1]
        prob = probabilities(s, k)
        fdes = []
        for y in out.trajs:
            counted, _, fde, _ = scene_errors(y, batch.gt, valid, prob)
            fdes.append(fde)
        keep["fde"].append(torch.stack(fdes, dim=1))
        keep["counted"].append(counted)
        keep["scores"].append(torch.stack(out.scores, dim=1))  # [S, I + 1, K]
        keep["valid_steps"].append(valid.sum(-1))
    return {n: torch.cat(v) for n, v in keep.items()} | {"weights": str(weights), "scenes": str(scenes_path)}


def head_scores(model, states: torch.Tensor) -> torch.Tensor:
    """Scores [S, I + 1, K] of states [S, I + 1, K, 64] as the model computes them."""
    s, n, k, d = states.shape
    gru, head = model.refine_score_decoder
    hidden, _ = gru(states.permute(1, 0, 2, 3).reshape(n, s * k, d))
    return head(hidden + model.pos_embed[:n]).reshape(n, s, k).permute(1, 0, 2)


def best_modes(f: dict) -> torch.Tensor:
    return f["errors"].argmin(-1)  # [S, I + 1]


def loss_of(scores: torch.Tensor, f: dict, idx, kind: str) -> torch.Tensor:
    target = f["target"][idx]
    n = target.shape[1]
    if kind.endswith("-all"):
        picked, goal = scores, target.unsqueeze(-1).expand_as(scores)
    else:
        picked = scores.gather(2, best_modes(f)[idx].unsqueeze(-1)).squeeze(-1)
        goal = target
    if kind == "l1":
        return F.l1_loss(picked, goal)
    if kind in ("mixed", "mixed-all"):
        # The official L1 on the backbone's state (its median: the skip stays rare), the squared
        # error (the mean: calibrated) on the states after iterations.
        return (F.l1_loss(picked[:, :1], goal[:, :1]) + F.mse_loss(picked[:, 1:], goal[:, 1:]) * (n - 1)) / n
    if kind in ("mse", "mse-all"):
        return F.mse_loss(picked, goal)
    if kind in ("diff", "diff-all"):
        # The squared error of the scores and of their step-to-step changes, which are what the
        # stop rules read.
        step, change = picked[:, 1:] - picked[:, :-1], goal[:, 1:] - goal[:, :-1]
        return F.mse_loss(picked, goal) + F.mse_loss(step, change)
    if kind in ("bce", "bce-all"):
        return F.binary_cross_entropy(picked.clamp(1e-5, 1 - 1e-5), goal)
    # rank-all: the step-to-step change of every mode's score should have the target's sign.
    step = picked[:, 1:] - picked[:, :-1]
    change = (goal[:, 1:] - goal[:, :-1])
    sign = torch.sign(change)
    ranking = (F.softplus(-20.0 * sign * step) * (change.abs() > 0.05)).mean()
    return F.mse_loss(picked, goal) + 0.1 * ranking


def reduce_max(scores: torch.Tensor) -> torch.Tensor:
    return scores.max(-1).values


def replay(q: torch.Tensor, fde: torch.Tensor, counted: torch.Tensor, threshold=0.5, margin=0.0,
           max_iterations=None, fixed=False) -> dict:
    """Algorithm 1 on reduced scores q [S, I + 1]: skip when q0 > threshold, after iteration i
    stop unless q_i >= q_{i-1} + margin (margin 0: the paper's "stop when the score falls").
    Returns mean iterations and minFDE of the counted scenes."""
    s, n = q.shape
    last = n - 1 if max_iterations is None else max_iterations
    its = torch.zeros(s, dtype=torch.long)
    running = torch.ones(s, dtype=torch.bool) if fixed else ~(q[:, 0] > threshold)
    for i in range(1, last + 1):
        its[running] = i
        if not fixed:
            running = running & ~(q[:, i] < q[:, i - 1] + margin)
    chosen = fde.gather(1, its.unsqueeze(1)).squeeze(1)
    c = counted
    return {"iterations": float(its.float().mean()), "min_fde": float(chosen[c].mean())}


def budget_replay(q, fde, counted, budget: float, threshold=0.5, margin=0.0, chunk=128) -> dict:
    """The greedy budget of the driver, chunk by chunk: each round refines the lowest-scored
    running scenes the remaining scene-iterations pay for."""
    s, n = q.shape
    its = torch.zeros(s, dtype=torch.long)
    for first in range(0, s, chunk):
        rows = torch.arange(first, min(first + chunk, s))
        remaining = int(math.floor(budget * len(rows) + 1e-6))
        previous = q[rows, 0].clone()
        active = [int(r) for r in rows if not (q[r, 0] > threshold)]
        for i in range(1, n):
            if remaining <= 0 or not active:
                break
            if len(active) > remaining:
                active = sorted(sorted(active, key=lambda r: (float(previous[r - first]), r))[:remaining])
            remaining -= len(active)
            still = []
            for r in active:
                its[r] = i
                if not (q[r, i] < previous[r - first] + margin):
                    still.append(r)
                previous[r - first] = q[r, i]
            active = still
    chosen = fde.gather(1, its.unsqueeze(1)).squeeze(1)
    return {"iterations": float(its.float().mean()), "min_fde": float(chosen[counted].mean())}


def auc(positive: torch.Tensor, negative: torch.Tensor) -> float:
    """P(a positive's signal > a negative's), ties half."""
    if positive.numel() == 0 or negative.numel() == 0:
        return float("nan")
    both = torch.cat([positive, negative]).double()
    ranks = torch.empty_like(both)
    order = both.argsort()
    ranks[order] = torch.arange(1, both.numel() + 1, dtype=torch.double)
    # average ranks of ties
    values, inverse, counts = torch.unique(both, return_inverse=True, return_counts=True)
    sums = torch.zeros_like(values).scatter_add_(0, inverse, ranks)
    ranks = (sums / counts)[inverse]
    p = positive.numel()
    return float((ranks[:p].sum() - p * (p + 1) / 2) / (p * negative.numel()))


def calibration(scores: torch.Tensor, f: dict, bins: int = 10) -> dict:
    """Per state: mean predicted score of the best mode, mean target, their correlation; the
    reliability curve (predicted bins -> mean target, states 1..I pooled); the AUC of the stop
    decision (the reduced score falls, against the best mode's error not improving by more than
    1 cm per valid step)."""
    c = f["counted"]
    picked = scores.gather(2, best_modes(f).unsqueeze(-1)).squeeze(-1)[c].double()
    target = f["target"][c].double()
    per_state = []
    for i in range(picked.shape[1]):
        p, t = picked[:, i], target[:, i]
        corr = float(torch.corrcoef(torch.stack([p, t]))[0, 1]) if p.std() > 0 and t.std() > 0 else float("nan")
        per_state.append({"state": i, "predicted": float(p.mean()), "target": float(t.mean()), "corr": corr})
    later_p, later_t = picked[:, 1:].reshape(-1), target[:, 1:].reshape(-1)
    edges = torch.linspace(0, 1, bins + 1, dtype=torch.double)
    curve = []
    for b in range(bins):
        inside = (later_p >= edges[b]) & ((later_p < edges[b + 1]) | (b == bins - 1))
        if inside.any():
            curve.append({"bin": [float(edges[b]), float(edges[b + 1])], "n": int(inside.sum()),
                          "predicted": float(later_p[inside].mean()), "target": float(later_t[inside].mean())})
    q = reduce_max(scores)[c].double()
    d = f["errors"][c].min(-1).values.double()
    tol = TOLERANCE * f["valid_steps"][c].double().unsqueeze(1)
    fall = q[:, :-1] - q[:, 1:]  # how much the score fell at iteration i
    no_gain = ~(d[:, 1:] < d[:, :-1] - tol)
    return {"per_state": per_state, "reliability": curve,
            "stop_auc": auc(fall[no_gain], fall[~no_gain]),
            "no_gain_share": float(no_gain.double().mean())}


def fit(args) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    model = load_model(args.weights)
    for name, p in model.named_parameters():
        p.requires_grad_(name.startswith(HEAD_PREFIX))
    head = model.refine_score_decoder
    # Features already loaded (joint_calibrate's views) or the files of `features`.
    train = getattr(args, "train_features", None) or torch.load(args.train, weights_only=False)
    val = getattr(args, "val_features", None) or torch.load(args.val, weights_only=False)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    optimizer = torch.optim.AdamW(head.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    s = train["states"].shape[0]
    steps = args.epochs * math.ceil(s / args.batch_size)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda step: 0.5 * (1.0 + math.cos(math.pi * min(step, steps) / steps)))
    generator = torch.Generator().manual_seed(args.seed)
    started = time.monotonic()
    all_val = torch.arange(val["states"].shape[0])

    def validate():
        with torch.no_grad():
            return float(loss_of(head_scores(model, val["states"]), val, all_val, args.loss))

    log = [{"epoch": -1, "val_loss": validate()}]
    best = (log[0]["val_loss"], -1, {k: v.clone() for k, v in head.state_dict().items()})
    for epoch in range(args.epochs):
        order = torch.randperm(s, generator=generator)
        for first in range(0, s, args.batch_size):
            idx = order[first:first + args.batch_size]
            loss = loss_of(head_scores(model, train["states"][idx]), train, idx, args.loss)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
        log.append({"epoch": epoch, "val_loss": validate(), "seconds": time.monotonic() - started})
        print(json.dumps(log[-1]), flush=True)
        if log[-1]["val_loss"] < best[0]:
            best = (log[-1]["val_loss"], epoch, {k: v.clone() for k, v in head.state_dict().items()})
        if time.monotonic() - started > 60 * args.max_minutes:
            print("time guard: stopping", flush=True)
            break
    head.load_state_dict(best[2])
    settings = {"loss": args.loss, "epochs": args.epochs, "best_epoch": best[1], "lr": args.lr,
                "batch_size": args.batch_size, "weight_decay": args.weight_decay, "seed": args.seed,
                "train": str(args.train), "val": str(args.val), "best_val_loss": best[0],
                "train_scenes": s, "seconds": round(time.monotonic() - started, 1)}
    settings.update(getattr(args, "settings_extra", None) or {})  # joint_calibrate's target
    (out_dir / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in log))
    torch.save({n: v for n, v in model.state_dict().items() if n.startswith(HEAD_PREFIX)}, out_dir / "head.pt")
    if args.export:
        export(args.weights, out_dir / "head.pt", args.export, settings, dict(args.meta or []))
    return settings


def export(weights: str, head_path, out: str, settings: dict, extra: dict) -> None:
    """The weight file `weights` with the head's tensors replaced, every other tensor and the
    metadata kept, plus `score_head` (the settings) and `extra`."""
    from safetensors.torch import save_file

    tensors, metadata = read_safetensors(weights)
    head = torch.load(head_path, weights_only=True)
    for name, value in head.items():
        if name not in tensors or tensors[name].shape != value.shape:
            raise ValueError(f"{name}: not a score-head tensor of {weights}")
        tensors[name] = value.detach().to(torch.float32).contiguous()
    meta = dict(metadata)
    meta["score_head"] = json.dumps(settings)
    meta.update({k: str(v) for k, v in extra.items()})
    path = Path(out)
    tmp = path.with_name(path.name + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)


def report(args) -> dict:
    f = torch.load(args.features, weights_only=False)
    if args.weights:
        model = load_model(args.weights)
        with torch.no_grad():
            scores = head_scores(model, f["states"])
    else:
        scores = f["scores"]
    q = reduce_max(scores)
    out = {"fixed": [replay(q, f["fde"], f["counted"], max_iterations=i, fixed=True) for i in range(q.shape[1])]}
    out["rules"] = {f"{'fall' if m == 0 else f'plateau:{m}'}": replay(q, f["fde"], f["counted"], margin=m)
                    for m in args.margins}
    out["budget2"] = budget_replay(q, f["fde"], f["counted"], 2.0)
    out["budget2_plateau"] = {str(m): budget_replay(q, f["fde"], f["counted"], 2.0, margin=m) for m in args.margins}
    out["calibration"] = calibration(scores, f)
    print(json.dumps(out, indent=1))
    return out


def main(argv=None) -> None:
    from .train import parse_meta

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("features")
    a.add_argument("--weights", required=True)
    a.add_argument("--scenes", required=True)
    a.add_argument("--out", required=True)
    a.add_argument("--threads", type=int, default=1)
    b = sub.add_parser("fit")
    b.add_argument("--weights", required=True)
    b.add_argument("--train", required=True)
    b.add_argument("--val", required=True)
    b.add_argument("--out-dir", required=True)
    b.add_argument("--loss", choices=LOSSES, default="mse-all")
    b.add_argument("--epochs", type=int, default=40)
    b.add_argument("--batch-size", type=int, default=128)
    b.add_argument("--lr", type=float, default=2e-3)
    b.add_argument("--weight-decay", type=float, default=1e-4)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--threads", type=int, default=1)
    b.add_argument("--max-minutes", type=float, default=20)
    b.add_argument("--export", default=None)
    b.add_argument("--meta", type=parse_meta, action="append")
    c = sub.add_parser("report")
    c.add_argument("--features", required=True)
    c.add_argument("--weights", default=None, help="score with this file's head (default: the features' own scores)")
    c.add_argument("--margins", type=float, nargs="*", default=[0.0, 0.01, 0.02, 0.05, 0.1])
    args = p.parse_args(argv)
    if args.command == "features":
        torch.set_num_threads(args.threads)
        started = time.monotonic()
        f = features(args.weights, args.scenes)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        torch.save(f, args.out)
        print(f"{f['states'].shape[0]} scenes in {time.monotonic() - started:.0f} s -> {args.out}")
    elif args.command == "fit":
        print(json.dumps(fit(args)))
    else:
        report(args)


if __name__ == "__main__":
    main()
