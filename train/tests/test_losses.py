"""The training loss against a scene-by-scene transcription of docs/model.md's "Training" text, its
use of gt_valid, and a short overfit that must lower it."""

import math
import unittest

import torch

from common import fixture
from smartrefine_train.losses import refinement_loss
from smartrefine_train.train import cosine_schedule, parameter_groups, train_step


def reference_loss(out, gt, valid):
    """Loops over scenes and iterations, written from the text, for comparison."""
    iterations = len(out.offsets)
    scenes, modes = gt.shape[0], out.trajs[0].shape[1]
    trajs = [out.trajs[0]]
    for offset in out.offsets:
        trajs.append(trajs[-1] + offset)
    nll_sum = [0.0] * iterations
    nll_count = 0
    ce = [[] for _ in range(iterations)]
    l1 = [[] for _ in range(iterations + 1)]
    for s in range(scenes):
        mask = valid[s]
        nsteps = int(mask.sum())
        nll_count += 2 * nsteps

        def l2(i, k):
            e = torch.sqrt(((trajs[i][s, k] - gt[s]) ** 2).sum(-1))
            return (e * mask).sum()

        d = [[l2(i, k) for k in range(modes)] for i in range(iterations + 1)]
        best = [min(range(modes), key=lambda k: float(d[i][k].detach())) for i in range(iterations + 1)]
        dbest = [d[i][best[i]] for i in range(iterations + 1)]
        value = lambda t: float(t.detach())
        dmax, dmin = max(dbest, key=value), min(dbest, key=value)
        for i in range(iterations + 1):
            target = torch.clamp((dmax - dbest[i]) / (dmax - dmin + 1e-6), 0, 1)
            l1[i].append(torch.abs(out.scores[i][s, best[i]] - target))
            if i == 0 or nsteps == 0:
                continue
            b = best[i]
            loc, scale = trajs[i][s, b][mask], out.scales[i - 1][s, b][mask]
            nll_sum[i - 1] = nll_sum[i - 1] + (torch.log(2 * scale) + torch.abs(gt[s][mask] - loc) / scale).sum()
            soft = torch.softmax(torch.stack([-d[i][k].detach() / nsteps for k in range(modes)]), 0)
            logp = torch.log_softmax(out.logits[i - 1][s], 0)
            ce[i - 1].append(-(soft * logp).sum())
    reg = sum(n / nll_count for n in nll_sum) / iterations
    cls = sum(torch.stack(c).mean() for c in ce) / iterations
    score = sum(torch.stack(v).mean() for v in l1) / (iterations + 1)
    return reg + cls + 0.01 * score, reg, cls, score


class LossMatchesText(unittest.TestCase):
    def setUp(self):
        torch.manual_seed(0)
        model, scenes, _ = fixture("argo1")
        self.model, self.scenes = model.double().train(), scenes.to(torch.float64)
        for m in self.model.modules():
            if isinstance(m, torch.nn.Dropout):
                m.p = 0.0
        # Make the ground truth close to the proposals, so refinement matters.
        self.gt = self.scenes.traj[:, 0] + 0.3 * torch.randn_like(self.scenes.traj[:, 0])
        valid = torch.ones(self.scenes.scenes, self.scenes.steps, dtype=torch.bool)
        valid[1, 20:] = False
        valid[4, :] = False  # a scene with no valid step
        valid[5, ::3] = False
        self.valid = valid

    def grads(self, loss):
        self.model.zero_grad()
        loss.backward()
        return {n: p.grad.clone() for n, p in self.model.named_parameters() if p.grad is not None}

    def test_value_and_gradients(self):
        out = self.model(self.scenes)
        parts = refinement_loss(out, self.gt, self.valid)
        total, reg, cls, score = reference_loss(out, self.gt, self.valid)
        for a, b in ((parts.total, total), (parts.regression, reg), (parts.classification, cls), (parts.score, score)):
            self.assertAlmostEqual(float(a.detach()), float(b.detach()), places=10)
        g_ours = self.grads(parts.total)
        out = self.model(self.scenes)
        g_ref = self.grads(reference_loss(out, self.gt, self.valid)[0])
        self.assertEqual(set(g_ours), set(g_ref))
        self.assertEqual(len(g_ours), len(list(self.model.parameters())), "every parameter gets a gradient")
        for name in g_ours:
            torch.testing.assert_close(g_ours[name], g_ref[name], atol=1e-10, rtol=1e-8, msg=name)

    def test_invalid_steps_are_ignored(self):
        with torch.no_grad():
            out = self.model(self.scenes)
            base = refinement_loss(out, self.gt, self.valid).total
            garbage = self.gt.clone()
            garbage[~self.valid] = 1e4
            self.assertAlmostEqual(float(refinement_loss(out, garbage, self.valid).total), float(base), places=10)
            all_valid = torch.ones_like(self.valid)
            self.assertNotAlmostEqual(float(refinement_loss(out, garbage, all_valid).total), float(base), places=3)

    def test_detached_score_target_changes_only_gradients(self):
        out = self.model(self.scenes)
        a = refinement_loss(out, self.gt, self.valid)
        g_official = self.grads(a.total)
        out = self.model(self.scenes)
        b = refinement_loss(out, self.gt, self.valid, detach_score_target=True)
        self.assertEqual(float(a.total.detach()), float(b.total.detach()))
        g_detached = self.grads(b.total)
        name = "refine_decoder.0.loc.3.weight"  # offsets feed the score target only when it is not detached
        self.assertFalse(torch.allclose(g_official[name], g_detached[name], atol=0, rtol=1e-12))


class Schedule(unittest.TestCase):
    def test_weight_decay_groups(self):
        model, _, _ = fixture("argo1")
        decay, no_decay = parameter_groups(model, 1e-4)
        names = {id(p): n for n, p in model.named_parameters()}
        decayed = {names[id(p)] for p in decay["params"]}
        self.assertIn("refine_score_decoder.0.weight_hh_l0", decayed)
        self.assertIn("target_al_encoder.0.lin_q.weight", decayed)
        for n in ("pos_embed", "target_al_encoder.1.norm1.weight", "fc_encoder.0.bias",
                  "target_al_encoder.0.turn_direction_embed", "refine_score_decoder.0.bias_ih_l0"):
            self.assertNotIn(n, decayed)
        self.assertEqual(len(decay["params"]) + len(no_decay["params"]), len(list(model.parameters())))

    def test_cosine_reaches_zero(self):
        p = torch.nn.Parameter(torch.zeros(1))
        opt = torch.optim.AdamW([p], lr=1.0)
        sched = cosine_schedule(opt, 10)
        lrs = []
        for _ in range(10):
            lrs.append(sched.get_last_lr()[0])
            opt.step()
            sched.step()
        self.assertEqual(lrs[0], 1.0)
        self.assertAlmostEqual(lrs[5], 0.5, places=12)
        self.assertAlmostEqual(sched.get_last_lr()[0], 0.0, places=12)
        self.assertTrue(all(a > b for a, b in zip(lrs, lrs[1:])))


class Overfit(unittest.TestCase):
    def test_loss_falls_on_a_tiny_batch(self):
        torch.manual_seed(0)
        model, scenes, _ = fixture("argo1")
        model.reset_parameters()
        batch = scenes.select([0, 1, 2, 3])
        batch.gt = batch.traj[:, 2] + torch.linspace(0, 2, batch.steps).view(1, -1, 1)
        opt = torch.optim.AdamW(parameter_groups(model, 1e-4), lr=2e-3)
        losses = [train_step(model, batch, opt)["total"] for _ in range(25)]
        self.assertTrue(all(math.isfinite(v) for v in losses))
        self.assertLess(sum(losses[-5:]) / 5, 0.8 * sum(losses[:5]) / 5, f"losses {losses}")


if __name__ == "__main__":
    unittest.main()
