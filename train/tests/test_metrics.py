"""Metrics on hand-computed cases (the engine's definitions)."""

import unittest

import torch

import common  # noqa: F401  (puts the package on the path)
from smartrefine_train.metrics import evaluate


class Metrics(unittest.TestCase):
    def setUp(self):
        # One scene, two modes, two steps.
        self.traj = torch.tensor([[[[1.0, 0.0], [2.0, 0.0]], [[1.0, 1.0], [2.0, 3.0]]]])
        self.gt = torch.tensor([[[1.0, 0.0], [2.0, 1.0]]])

    def test_best_mode_by_endpoint(self):
        m = evaluate(self.traj, self.gt, torch.ones(1, 2, dtype=torch.bool))
        self.assertEqual(m["scenes"], 1)
        self.assertAlmostEqual(m["min_fde"], 1.0)
        self.assertAlmostEqual(m["min_ade"], 0.5)
        self.assertEqual(m["miss_rate"], 0.0)
        self.assertAlmostEqual(m["brier_min_fde"], 1.25, places=6)

    def test_validity_moves_the_endpoint(self):
        m = evaluate(self.traj, self.gt, torch.tensor([[True, False]]), logits=torch.tensor([[10.0, 0.0]]))
        self.assertAlmostEqual(m["min_fde"], 0.0)
        self.assertLess(m["brier_min_fde"], 1e-6)

    def test_scene_without_valid_steps_is_not_counted(self):
        traj = torch.cat([self.traj, self.traj + 5])
        gt = torch.cat([self.gt, self.gt])
        valid = torch.tensor([[True, True], [False, False]])
        m = evaluate(traj, gt, valid, prob=torch.tensor([[3.0, 1.0], [1.0, 1.0]]))
        self.assertEqual(m["scenes"], 1)
        self.assertAlmostEqual(m["brier_min_fde"], 1.0 + 0.25**2, places=6)


if __name__ == "__main__":
    unittest.main()
