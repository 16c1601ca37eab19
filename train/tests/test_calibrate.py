"""Score-head calibration (`calibrate.py`): the replay of Algorithm 1 on scripted scores, a short
head-only fit whose export keeps every other tensor bit for bit, and features that reproduce the
model's own scores."""

import tempfile
import unittest
from pathlib import Path

import torch

from common import FIXTURES, read_safetensors
from smartrefine_train import calibrate

WEIGHTS = FIXTURES / "argo1.weights.safetensors"
SCENES = FIXTURES / "argo1.scenes.safetensors"


class ReplayTest(unittest.TestCase):
    def test_skip_and_both_stop_rules(self):
        q = torch.tensor([
            [0.9, 0.9, 0.9, 0.9, 0.9, 0.9],  # skipped
            [0.1, 0.2, 0.3, 0.25, 0.4, 0.5],  # falls after iteration 3
            [0.1, 0.15, 0.16, 0.17, 0.3, 0.4],  # rises by 0.05, then 0.01
            [0.2, 0.2, 0.2, 0.2, 0.2, 0.2],  # flat
        ])
        # FDE of state i is 10 - i, so the chosen state's FDE says where each scene stopped.
        fde = (10.0 - torch.arange(6.0)).expand(4, 6).double()
        counted = torch.ones(4, dtype=torch.bool)
        fall = calibrate.replay(q, fde, counted)
        self.assertAlmostEqual(fall["iterations"], (0 + 3 + 5 + 5) / 4)
        plateau = calibrate.replay(q, fde, counted, margin=0.02)
        self.assertAlmostEqual(plateau["iterations"], (0 + 3 + 2 + 1) / 4)
        self.assertAlmostEqual(plateau["min_fde"], (10 + 7 + 8 + 9) / 4)
        fixed = calibrate.replay(q, fde, counted, max_iterations=2, fixed=True)
        self.assertEqual(fixed["iterations"], 2.0)
        budget = calibrate.budget_replay(q, fde, counted, 1.0)
        self.assertLessEqual(budget["iterations"], 1.0)

    def test_auc(self):
        self.assertEqual(calibrate.auc(torch.tensor([3.0, 4.0]), torch.tensor([1.0, 2.0])), 1.0)
        self.assertEqual(calibrate.auc(torch.tensor([1.0]), torch.tensor([1.0])), 0.5)


class FitTest(unittest.TestCase):
    def test_features_fit_and_export(self):
        f = calibrate.features(str(WEIGHTS), str(SCENES))
        model = calibrate.load_model(WEIGHTS)
        with torch.no_grad():
            again = calibrate.head_scores(model, f["states"])
        torch.testing.assert_close(again, f["scores"], atol=1e-6, rtol=0)
        with tempfile.TemporaryDirectory() as tmp:
            torch.save(f, Path(tmp) / "f.pt")
            args = calibrate.argparse.Namespace(
                weights=str(WEIGHTS), train=str(Path(tmp) / "f.pt"), val=str(Path(tmp) / "f.pt"),
                out_dir=tmp, loss="mixed", epochs=2, batch_size=4, lr=1e-2, weight_decay=0.0,
                seed=0, threads=1, max_minutes=5, export=str(Path(tmp) / "new.safetensors"), meta=[])
            calibrate.fit(args)
            new, meta = read_safetensors(Path(tmp) / "new.safetensors")
        old, old_meta = read_safetensors(WEIGHTS)
        self.assertEqual(set(new), set(old))
        self.assertIn("score_head", meta)
        for name in old:
            if name.startswith(calibrate.HEAD_PREFIX):
                continue
            self.assertTrue(torch.equal(new[name], old[name]), name)
        self.assertTrue(any(not torch.equal(new[n], old[n]) for n in old if n.startswith(calibrate.HEAD_PREFIX)))


if __name__ == "__main__":
    unittest.main()
