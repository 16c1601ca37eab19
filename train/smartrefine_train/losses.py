"""The official training loss (docs/model.md, "Training"), per batch:

    loss = mean_i NLL_i + mean_i CE_i + 0.01 * mean_{i=0..I} L1_i

- Y_i = proposals + offsets of iterations 1..i (all with gradients: the inputs between
  iterations are detached, the summed trajectory in the loss is not).
- d_i[s, k] = sum over valid steps of |Y_i[s, k, t] - gt[s, t]|; best mode b_i = argmin_k d_i.
- NLL_i: Laplace negative log-likelihood of the best mode's Y_i with iteration i's scale, mean over
  the valid (step, coordinate) elements of the batch; the scale is clamped below at 1e-6 in the
  forward value only.
- CE_i: cross-entropy of iteration i's logits against softmax_k(-d_i / valid steps) (detached),
  over scenes with at least one valid step.
- L1_i: |score_i[s, b_i] - target_i[s]| averaged over scenes, target_i =
  clamp((dmax - min_k d_i) / (dmax - dmin + 1e-6), 0, 1), dmax/dmin over i = 0..I of min_k d_i
  (i = 0: the backbone). As in the official code the target keeps its gradient
  (`detach_score_target` turns that off).

Beyond the official loss, `smooth_weight` > 0 adds a smoothness term over every mode, not only the
best one: the mean over iterations, scenes, modes and steps of |O[t+1] - 2 O[t] + O[t-1]| for the
refinement's total offset O_i = Y_i - Y_0, with O = 0 at the present and the step before it (the
offsets start from rest at the agent). The proposals are smooth, so this keeps the refined
trajectories as smooth as they are; the official loss supervises only the best mode, which leaves
the other modes' offsets free to zigzag."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from .model import RefineOutput

SCORE_WEIGHT = 0.01
LAPLACE_EPS = 1e-6


@dataclass
class LossParts:
    total: torch.Tensor
    regression: torch.Tensor  # mean over iterations of the Laplace NLL
    classification: torch.Tensor  # mean over iterations of the soft-target cross-entropy
    score: torch.Tensor  # mean over I + 1 scores of the L1 term (before the 0.01 weight)
    smoothness: torch.Tensor  # mean second difference of the total offsets (before its weight)

    def items(self) -> dict[str, float]:
        keys = ("total", "regression", "classification", "score", "smoothness")
        return {k: float(getattr(self, k).detach()) for k in keys}


def summed_l2(traj: torch.Tensor, gt: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Sum over valid steps of the L2 error, [S, K] for `traj` [S, K, T, 2], `gt` [S, T, 2]."""
    return (torch.norm(traj - gt.unsqueeze(1), p=2, dim=-1) * valid.unsqueeze(1).to(traj.dtype)).sum(-1)


def score_targets(trajs: list, gt: torch.Tensor, valid: torch.Tensor) -> tuple[list, torch.Tensor]:
    """The official quality-score target of each state: the summed L2 errors [S, K] of every
    state in `trajs` (I + 1 of [S, K, T, 2]) and the targets [I + 1, S],
    clamp((d_max - d_i) / (d_max - d_min + 1e-6), 0, 1) with d_i the best mode's error."""
    errors = [summed_l2(y, gt, valid) for y in trajs]
    best_error = torch.stack([e.min(dim=-1).values for e in errors])  # [I + 1, S]
    low, high = best_error.min(0).values, best_error.max(0).values
    return errors, ((high - best_error) / ((high - low) + 1e-6)).clamp(0, 1)


def laplace_nll(loc: torch.Tensor, scale: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean of log(2 b) + |y - mu| / b; b clamped at LAPLACE_EPS without touching its gradient."""
    scale = scale + (scale.clamp(min=LAPLACE_EPS) - scale).detach()
    return (torch.log(2 * scale) + torch.abs(target - loc) / scale).mean()


def second_difference(offset: torch.Tensor, segments: int = 1, boundary_weight: float = 1.0) -> torch.Tensor:
    """Mean of |O[t+1] - 2 O[t] + O[t-1]| over [..., T, 2] offsets, with two zero steps before
    the first (the present and the step before it). The two terms across each joint between
    `segments` equal segments (whose offsets come from different anchors) count
    `boundary_weight` times."""
    zeros = offset.new_zeros(offset.shape[:-2] + (2, 2))
    padded = torch.cat((zeros, offset), dim=-2)
    d2 = padded[..., 2:, :] - 2 * padded[..., 1:-1, :] + padded[..., :-2, :]
    # The norm with a tiny floor inside the root keeps its gradient finite where d2 = 0.
    norms = torch.sqrt((d2 * d2).sum(-1) + 1e-12)
    if segments > 1 and boundary_weight != 1.0:
        steps = offset.shape[-2]
        weights = offset.new_ones(steps)
        for s in range(1, segments):
            first = s * steps // segments  # first step of segment s
            weights[first:first + 2] = boundary_weight
        norms = norms * weights
    return norms.mean()


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    return torch.sum(-target * F.log_softmax(logits, dim=-1), dim=-1).mean()


def refinement_loss(
    out: RefineOutput,
    gt: torch.Tensor,
    valid: torch.Tensor,
    temperature: float = 1.0,
    detach_score_target: bool = False,
    smooth_weight: float = 0.0,
    segments: int = 1,
    boundary_weight: float = 1.0,
) -> LossParts:
    iterations = len(out.offsets)
    if iterations == 0:
        raise ValueError("the loss needs at least one refinement iteration")
    scenes = gt.shape[0]
    rows = torch.arange(scenes)
    valid = valid.bool()
    steps = valid.sum(-1)
    has_steps = steps > 0

    trajs = [out.trajs[0]]
    for offset in out.offsets:
        trajs.append(trajs[-1] + offset)
    errors, targets = score_targets(trajs, gt, valid)
    if detach_score_target:
        targets = targets.detach()

    score = 0.0
    regression = 0.0
    classification = 0.0
    for i, error in enumerate(errors):
        best = error.argmin(dim=-1)
        score = score + F.l1_loss(out.scores[i][rows, best], targets[i])
        if i == 0:
            continue
        if not bool(has_steps.any()):
            # Nothing to fit: keep the graph but add zero (the official code would give NaN).
            regression = regression + 0.0 * out.scales[i - 1].sum()
            classification = classification + 0.0 * out.logits[i - 1].sum()
            continue
        loc = trajs[i][rows, best][valid]
        scale = out.scales[i - 1][rows, best][valid]
        regression = regression + laplace_nll(loc, scale, gt[valid])
        soft = F.softmax(-error[has_steps] / steps[has_steps].unsqueeze(-1) / temperature, dim=-1).detach()
        classification = classification + soft_cross_entropy(out.logits[i - 1][has_steps], soft)
    regression = regression / iterations
    classification = classification / iterations
    score = score / (iterations + 1)
    smoothness = sum(second_difference(y - trajs[0], segments, boundary_weight) for y in trajs[1:]) / iterations
    total = regression + classification + SCORE_WEIGHT * score
    if smooth_weight:
        total = total + smooth_weight * smoothness
    return LossParts(total=total, regression=regression, classification=classification, score=score,
                     smoothness=smoothness)
