"""Calibrating the score heads of joint weight files (issue 23, docs/joint.md "Calibrated score
heads"), as `calibrate.py` does for the per-agent files: only `refine_score_decoder.*` learns, on
the query states of the frozen joint model, and every other tensor is copied unchanged.

    # the head's inputs once per multi-agent scene set (`smartrefine synth --agents 4-12`)
    python -m smartrefine_train.joint_calibrate features --weights W --scenes S.safetensors --out F.pt
    # train the head with a target (agent / world / scene) and a loss of calibrate.LOSSES
    python -m smartrefine_train.joint_calibrate fit --weights W --train F1.pt --val F2.pt \\
        --target scene --loss mixed --out-dir runs/jcal/x --export NEW.safetensors
    # Algorithm 1 per scene replayed on a set's features, every reduction over agents
    python -m smartrefine_train.joint_calibrate report --features F3.pt --weights NEW.safetensors

Features are per agent (rows of the batch): the query states [A, I + 1, K, 64] after 0..I fixed
iterations, the scores, and three score targets per agent and state, each with the mode it
supervises (`best`):
- `agent`: the official target of the agent alone (its own best mode's summed L2 error d_i);
- `world`: the agent's error in its scene's best world (the joint training's world term);
- `scene`: the scene's target, from the best world's error summed over the scene's agents,
  given to every agent of the scene with the best world as its mode.
Each is clamp((e_max - e_i) / (e_max - e_min + 1e-6), 0, 1) over the states i. Two more, `gain`
and `gain-m`, leave the official meaning: the scene's avgMinFDE gain since the backbone's state,
relative or in metres, times a scale (`--gain-scale`), for every agent and the best world (see
`gain_target`). Per scene the
features keep avgMinFDE of every state (the best world's mean FDE over the counted agents, as
`joint.joint_metrics` and src/metrics/joint.rs define it), so the replay gives the engine's
schedule: a scene is skipped when its reduced score exceeds the threshold, and stops after
iteration i unless its score rose by the margin (src/schedule/joint.rs)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from types import SimpleNamespace

import torch

from . import calibrate
from .data import load_scenes
from .losses import summed_l2
from .weights import load_model

TARGETS = ("agent", "world", "scene", "gain", "gain-m")
# The gain targets' default scales (chosen on validation seed 233, docs/joint.md).
GAIN_SCALES = {"gain": 3.0, "gain-m": 0.5}
AGENT_REDUCTIONS = ("mean", "min", "max")


def _target(e: torch.Tensor) -> torch.Tensor:
    """The official normalisation over states of errors e [..., I + 1]."""
    low, high = e.min(-1, keepdim=True).values, e.max(-1, keepdim=True).values
    return ((high - e) / ((high - low) + 1e-6)).clamp(0, 1)


def _last_valid_fde(traj: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Per agent and mode the endpoint error at the last valid step, [A, K] (f64)."""
    a, _, t, _ = traj.shape
    step = torch.arange(t).expand(a, t)
    last = torch.where(valid, step, torch.full_like(step, -1)).max(-1).values.clamp(min=0)
    err = torch.norm(traj.double() - gt.double().unsqueeze(1), dim=-1)
    return err[torch.arange(a), :, last]


@torch.no_grad()
def features(weights: str, scenes_path: str, batch_scenes: int = 16, limit: int | None = None) -> dict:
    model = load_model(weights)
    model.eval()
    scenes = load_scenes(scenes_path)
    if limit is not None and limit < scenes.scene_count:
        scenes = scenes.select(list(range(limit)))
    keep = {n: [] for n in ("states", "scores", "agent_errors", "scene_errors", "agent_scene",
                            "agent_fde", "counted", "valid_steps")}
    scene_fde, scene_counted, sizes = [], [], []
    first_scene = 0
    for batch in scenes.minibatches(batch_scenes, shuffle=False):
        out = model(batch)
        a, k, s = batch.agents, batch.modes, batch.scene_count
        scene = batch.agent_scene
        valid = batch.valid_mask().bool()
        counted = valid.any(-1)
        keep["states"].append(torch.stack([x.reshape(k, a, -1).transpose(0, 1) for x in out.states], dim=1))
        keep["scores"].append(torch.stack(out.scores, dim=1))  # [A, I + 1, K]
        errors = torch.stack([summed_l2(y, batch.gt, valid) for y in out.trajs], dim=1)  # [A, I + 1, K]
        world = torch.zeros(s, errors.shape[1], k, dtype=errors.dtype).index_add_(0, scene, errors)
        keep["agent_errors"].append(errors)
        keep["scene_errors"].append(world[scene])  # the scene's summed errors, per world
        keep["agent_scene"].append(scene + first_scene)
        fde = torch.stack([_last_valid_fde(y, batch.gt, valid) for y in out.trajs], dim=1)  # [A, I + 1, K]
        keep["agent_fde"].append(fde)
        keep["counted"].append(counted)
        keep["valid_steps"].append(valid.sum(-1))
        w = counted.double()
        n = torch.zeros(s, dtype=torch.float64).index_add_(0, scene, w)
        sums = torch.zeros(s, fde.shape[1], k, dtype=torch.float64).index_add_(0, scene, fde * w.view(-1, 1, 1))
        scene_fde.append((sums / n.clamp(min=1).view(-1, 1, 1)).min(-1).values)  # [S, I + 1]
        scene_counted.append(n > 0)
        sizes.append(batch.offsets_of_agents()[1:] - batch.offsets_of_agents()[:-1])
        first_scene += s
    f = {n: torch.cat(v) for n, v in keep.items()}
    f.update(scene_fde=torch.cat(scene_fde), scene_counted=torch.cat(scene_counted), scene_sizes=torch.cat(sizes),
             weights=str(weights), scenes=str(scenes_path))
    return f


def gain_target(f: dict, target: str, scale: float | None = None) -> torch.Tensor:
    """Per agent and state [A, I + 1] its scene's avgMinFDE gain since the backbone's state,
    clamp(c (F_0 - F_i) / F_0, 0, 1) (`gain`) or clamp(c (F_0 - F_i) [m], 0, 1) (`gain-m`),
    F_i the scene's avgMinFDE after i iterations and c `scale`: a score that rises by what an
    iteration gained, so that a stop rule reading its rise stops where iterations stop paying."""
    c = GAIN_SCALES[target] if scale is None else scale
    fde = f["scene_fde"][f["agent_scene"]]  # [A, I + 1]
    gain = fde[:, :1] - fde
    if target == "gain":
        gain = gain / fde[:, :1].clamp(min=1e-6)
    return (c * gain).clamp(0, 1).to(f["agent_errors"].dtype)


def view(f: dict, target: str, scale: float | None = None) -> dict:
    """The features as `calibrate.fit` and `calibrate.loss_of` read them: `errors` [A, I + 1, K]
    whose argmin over modes is the supervised mode, `target` [A, I + 1]. `scale`: the gain
    targets' c (default `GAIN_SCALES`)."""
    if target not in TARGETS:
        raise ValueError(f"target {target!r}: one of {', '.join(TARGETS)}")
    if target.startswith("gain"):
        e = f["scene_errors"]  # the best world supervised
        t = gain_target(f, target, scale)
    elif target == "agent":
        e = f["agent_errors"]
        t = _target(e.min(-1).values)
    else:
        e = f["scene_errors"]  # best world = argmin over the scene's summed errors
        best = e.argmin(-1, keepdim=True)
        own = f["agent_errors"].gather(2, best).squeeze(-1)
        t = _target(own) if target == "world" else _target(e.gather(2, best).squeeze(-1))
    return {"states": f["states"], "errors": e, "target": t, "counted": f["counted"],
            "valid_steps": f["valid_steps"], "scores": f["scores"]}


def scene_scores(scores: torch.Tensor, f: dict, reduction: str) -> torch.Tensor:
    """Per scene and state the engine's decision score [S, I + 1]: each agent's max over modes
    (the default `ScoreReduce`), then `reduction` over the scene's agents."""
    q = scores.max(-1).values.double()  # [A, I + 1]
    scene = f["agent_scene"]
    s = f["scene_sizes"].numel()
    if reduction == "mean":
        total = torch.zeros(s, q.shape[1], dtype=torch.float64).index_add_(0, scene, q)
        return total / f["scene_sizes"].double().view(-1, 1)
    fill = float("inf") if reduction == "min" else float("-inf")
    out = torch.full((s, q.shape[1]), fill, dtype=torch.float64)
    index = scene.view(-1, 1).expand_as(q)
    return out.scatter_reduce(0, index, q, reduce="amin" if reduction == "min" else "amax")


def replay_scenes(q: torch.Tensor, f: dict, threshold=0.5, margin=0.03, fixed=False, max_iterations=None) -> dict:
    """Algorithm 1 per scene on decision scores q [S, I + 1] (calibrate.replay's rules): mean
    iterations per agent, avgMinFDE over the counted scenes."""
    s, n = q.shape
    last = n - 1 if max_iterations is None else max_iterations
    its = torch.zeros(s, dtype=torch.long)
    running = torch.ones(s, dtype=torch.bool) if fixed else ~(q[:, 0] > threshold)
    for i in range(1, last + 1):
        its[running] = i
        if not fixed:
            running = running & ~(q[:, i] < q[:, i - 1] + margin)
    chosen = f["scene_fde"].gather(1, its.unsqueeze(1)).squeeze(1)
    c, sizes = f["scene_counted"], f["scene_sizes"].double()
    return {"iterations_per_agent": float((its.double() * sizes).sum() / sizes.sum()),
            "avg_min_fde": float(chosen[c].mean()), "skipped_scenes": int((its == 0).sum())}


def report(features_path: str, weights: str | None, margins=(0.03,), threshold=0.5) -> dict:
    f = torch.load(features_path, weights_only=False)
    if weights:
        model = load_model(weights)
        with torch.no_grad():
            scores = calibrate.head_scores(model, f["states"])
    else:
        scores = f["scores"]
    q_any = scene_scores(scores, f, "mean")
    out = {"weights": weights or f["weights"], "features": str(features_path),
           "fixed": [replay_scenes(q_any, f, fixed=True, max_iterations=i) for i in range(q_any.shape[1])]}
    fixed = out["fixed"][-1]["avg_min_fde"]
    for reduction in AGENT_REDUCTIONS:
        q = scene_scores(scores, f, reduction)
        for m in margins:
            r = replay_scenes(q, f, threshold=threshold, margin=m)
            r["vs_fixed"] = r["avg_min_fde"] / fixed - 1
            out[f"{reduction} {'fall' if m == 0 else f'plateau:{m}'}"] = r
    for target in TARGETS:
        v = view(f, target)
        cal = calibrate.calibration(scores, v)
        out[f"calibration {target}"] = {"per_state": cal["per_state"], "stop_auc": cal["stop_auc"]}
    return out


def fit(args) -> dict:
    train, val = torch.load(args.train, weights_only=False), torch.load(args.val, weights_only=False)
    scale = getattr(args, "gain_scale", None)
    extra = {"target": args.target}
    if args.target.startswith("gain"):
        extra["gain_scale"] = GAIN_SCALES[args.target] if scale is None else scale
    fit_args = SimpleNamespace(**{**vars(args), "train_features": view(train, args.target, scale),
                                  "val_features": view(val, args.target, scale), "settings_extra": extra})
    return calibrate.fit(fit_args)


def main(argv=None) -> None:
    from .train import parse_meta

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("features")
    a.add_argument("--weights", required=True)
    a.add_argument("--scenes", required=True)
    a.add_argument("--out", required=True)
    a.add_argument("--limit", type=int, default=None, help="only the first LIMIT scenes")
    a.add_argument("--threads", type=int, default=1)
    b = sub.add_parser("fit")
    b.add_argument("--weights", required=True)
    b.add_argument("--train", required=True)
    b.add_argument("--val", required=True)
    b.add_argument("--out-dir", required=True)
    b.add_argument("--target", choices=TARGETS, default="scene")
    b.add_argument("--gain-scale", type=float, default=None, help="c of the gain targets (default GAIN_SCALES)")
    b.add_argument("--loss", choices=calibrate.LOSSES, default="mixed")
    b.add_argument("--epochs", type=int, default=20)
    b.add_argument("--batch-size", type=int, default=128)
    b.add_argument("--lr", type=float, default=2e-3)
    b.add_argument("--weight-decay", type=float, default=1e-4)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--threads", type=int, default=1)
    b.add_argument("--max-minutes", type=float, default=10)
    b.add_argument("--export", default=None)
    b.add_argument("--meta", type=parse_meta, action="append")
    c = sub.add_parser("report")
    c.add_argument("--features", required=True)
    c.add_argument("--weights", default=None, help="score with this file's head (default: the features' own scores)")
    c.add_argument("--margins", type=float, nargs="*", default=[0.03])
    c.add_argument("--threshold", type=float, default=0.5)
    args = p.parse_args(argv)
    if args.command == "features":
        torch.set_num_threads(args.threads)
        started = time.monotonic()
        f = features(args.weights, args.scenes, limit=args.limit)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        torch.save(f, args.out)
        print(f"{f['scene_sizes'].numel()} scenes, {f['states'].shape[0]} agents in "
              f"{time.monotonic() - started:.0f} s -> {args.out}")
    elif args.command == "fit":
        print(json.dumps(fit(args)))
    else:
        print(json.dumps(report(args.features, args.weights, args.margins, args.threshold), indent=1))


if __name__ == "__main__":
    main()
