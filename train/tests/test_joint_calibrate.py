"""Score-head calibration of joint weights (`joint_calibrate.py`, issue 23): the features of the
joint fixture reproduce the model's scores and the joint metrics, the per-scene replay of
Algorithm 1 on scripted scores (skip, both stop rules, iterations per agent), the reductions over
a scene's agents, the targets, and a short head-only fit whose export keeps every other tensor
and the `model = joint` metadata."""

import json
import tempfile
import unittest
from pathlib import Path

import torch

from common import FIXTURES, read_safetensors
from smartrefine_train import calibrate, joint_calibrate
from smartrefine_train.data import load_scenes
from smartrefine_train.joint import joint_metrics
from smartrefine_train.weights import load_model

WEIGHTS = FIXTURES / "joint.weights.safetensors"
SCENES = FIXTURES / "joint.scenes.safetensors"


def scripted(scene_sizes, fde) -> dict:
    """Features of scenes of `scene_sizes` agents with per-scene avgMinFDE `fde` [S, I + 1]."""
    sizes = torch.tensor(scene_sizes)
    return {"scene_sizes": sizes, "agent_scene": torch.repeat_interleave(torch.arange(len(sizes)), sizes),
            "scene_fde": torch.as_tensor(fde, dtype=torch.float64), "scene_counted": torch.ones(len(sizes), dtype=torch.bool),
            "agent_errors": torch.zeros(int(sizes.sum()), len(fde[0]), 2)}


class JointReplayTest(unittest.TestCase):
    def test_skip_stop_rules_and_iterations_per_agent(self):
        q = torch.tensor([
            [0.9, 0.9, 0.9, 0.9, 0.9, 0.9],  # skipped
            [0.1, 0.2, 0.3, 0.25, 0.4, 0.5],  # falls after iteration 3
            [0.1, 0.15, 0.16, 0.17, 0.3, 0.4],  # rises by 0.05, then 0.01
        ], dtype=torch.float64)
        # FDE of state i is 10 - i, so the chosen state says where each scene stopped.
        f = scripted([1, 2, 5], (10.0 - torch.arange(6.0)).expand(3, 6).tolist())
        fall = joint_calibrate.replay_scenes(q, f, margin=0.0)
        self.assertAlmostEqual(fall["iterations_per_agent"], (0 * 1 + 3 * 2 + 5 * 5) / 8)
        self.assertAlmostEqual(fall["avg_min_fde"], (10 + 7 + 5) / 3)
        self.assertEqual(fall["skipped_scenes"], 1)
        plateau = joint_calibrate.replay_scenes(q, f, margin=0.02)
        self.assertAlmostEqual(plateau["iterations_per_agent"], (0 + 3 * 2 + 2 * 5) / 8)
        fixed = joint_calibrate.replay_scenes(q, f, fixed=True, max_iterations=2)
        self.assertEqual(fixed["iterations_per_agent"], 2.0)

    def test_reductions_over_a_scenes_agents(self):
        f = scripted([1, 3], [[1.0, 1.0], [1.0, 1.0]])
        # per agent and state, two modes: the max over modes is what each reduction reads
        scores = torch.tensor([
            [[0.2, 0.1], [0.3, 0.0]],
            [[0.4, 0.6], [0.1, 0.1]],
            [[0.0, 0.2], [0.5, 0.2]],
            [[0.1, 0.1], [0.9, 0.3]],
        ])
        for reduction, want in (("mean", [[0.2, 0.3], [0.3, 0.5]]), ("min", [[0.2, 0.3], [0.1, 0.1]]),
                                ("max", [[0.2, 0.3], [0.6, 0.9]])):
            got = joint_calibrate.scene_scores(scores, f, reduction)
            torch.testing.assert_close(got, torch.tensor(want, dtype=torch.float64), msg=reduction)

    def test_gain_targets(self):
        f = scripted([2, 1], [[8.0, 6.0, 7.0], [2.0, 1.0, 0.0]])
        rel = joint_calibrate.gain_target(f, "gain", 2.0)
        want = torch.tensor([[0.0, 0.5, 0.25], [0.0, 0.5, 0.25], [0.0, 1.0, 1.0]])
        torch.testing.assert_close(rel, want)
        metres = joint_calibrate.gain_target(f, "gain-m", 0.25)
        torch.testing.assert_close(metres[2], torch.tensor([0.0, 0.25, 0.5]))
        torch.testing.assert_close(metres[0], torch.tensor([0.0, 0.5, 0.25]))
        with self.assertRaises(ValueError):
            joint_calibrate.view(f, "worlds")


class JointFeaturesTest(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.f = joint_calibrate.features(str(WEIGHTS), str(SCENES))

    def test_features_reproduce_the_scores_and_the_joint_metrics(self):
        f = self.f
        scenes = load_scenes(SCENES)
        self.assertEqual(f["states"].shape[0], scenes.agents)
        self.assertEqual(f["scene_sizes"].tolist(), [1, 2, 8, 30])
        model = load_model(WEIGHTS).eval()
        with torch.no_grad():
            again = calibrate.head_scores(model, f["states"])
            out = model(scenes)
        torch.testing.assert_close(again, f["scores"], atol=1e-6, rtol=0)
        for i in (0, len(out.trajs) - 1):
            want = joint_metrics(out.trajs[i], scenes)["avg_min_fde"]
            self.assertAlmostEqual(float(f["scene_fde"][:, i].mean()), want, places=9)
        for target in joint_calibrate.TARGETS:
            v = joint_calibrate.view(f, target)
            self.assertEqual(tuple(v["target"].shape), tuple(f["scores"].shape[:2]), target)
            self.assertTrue(bool(((v["target"] >= 0) & (v["target"] <= 1)).all()), target)
        # the scene target is one number per scene and state, the same for each of its agents
        t = joint_calibrate.view(f, "scene")["target"]
        for first, last in ((1, 3), (3, 11), (11, 41)):
            self.assertTrue(bool((t[first:last] == t[first]).all()))

    def test_head_only_fit_and_export(self):
        with tempfile.TemporaryDirectory() as tmp:
            torch.save(self.f, Path(tmp) / "f.pt")
            args = joint_calibrate.argparse.Namespace(
                weights=str(WEIGHTS), train=str(Path(tmp) / "f.pt"), val=str(Path(tmp) / "f.pt"), out_dir=tmp,
                target="gain", gain_scale=3.0, loss="mse-all", epochs=2, batch_size=8, lr=1e-2, weight_decay=0.0,
                seed=0, threads=1, max_minutes=5, export=str(Path(tmp) / "new.safetensors"), meta=[("note", "x")])
            settings = joint_calibrate.fit(args)
            new, meta = read_safetensors(Path(tmp) / "new.safetensors")
        old, old_meta = read_safetensors(WEIGHTS)
        self.assertEqual(settings["target"], "gain")
        self.assertEqual(json.loads(meta["score_head"])["gain_scale"], 3.0)
        self.assertEqual(meta["model"], "joint")
        self.assertEqual(meta["note"], "x")
        self.assertEqual(set(new), set(old))
        for name in old:
            if not name.startswith(calibrate.HEAD_PREFIX):
                self.assertTrue(torch.equal(new[name], old[name]), name)
        self.assertTrue(any(not torch.equal(new[n], old[n]) for n in old if n.startswith(calibrate.HEAD_PREFIX)))


if __name__ == "__main__":
    unittest.main()
