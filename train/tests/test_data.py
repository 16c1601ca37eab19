"""Scene-batch files: reading the fixture layout and the optional gt_valid / prob, sub-batches,
mini-batches, and clear errors for bad files."""

import tempfile
import unittest
from pathlib import Path

import torch
from safetensors.torch import save_file

from common import FIXTURES, read_safetensors
from smartrefine_train.data import SceneFileError, load_scenes, scene_metadata


class SceneFiles(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.dir = Path(self.tmp.name)
        self.tensors, _ = read_safetensors(FIXTURES / "argo1.scenes.safetensors")

    def tearDown(self):
        self.tmp.cleanup()

    def write(self, tensors, name="s.safetensors", metadata=None):
        path = self.dir / name
        save_file(tensors, str(path), metadata=metadata)
        return path

    def test_fixture_layout(self):
        b = load_scenes(FIXTURES / "argo1.scenes.safetensors")
        self.assertEqual((b.scenes, b.modes, b.steps), (8, 6, 30))
        self.assertEqual(b.lane_positions.shape[0], int(b.lane_offsets[-1]))
        self.assertIsNotNone(b.gt)
        self.assertIsNone(b.gt_valid)
        self.assertTrue(bool(b.valid_mask().all()))
        self.assertEqual(b.lane_scene.shape[0], b.lane_positions.shape[0])
        self.assertEqual(int((b.lane_scene == 6).sum()), 0, "scene 6 has no lane points")

    def test_optional_tensors(self):
        t = dict(self.tensors)
        valid = torch.ones(8, 30, dtype=torch.uint8)
        valid[2, 10:] = 0
        t["gt_valid"] = valid
        t["prob"] = torch.full((8, 6), 1 / 6)
        b = load_scenes(self.write(t, metadata={"seed": "7", "config": "argo1"}))
        self.assertEqual(b.gt_valid.dtype, torch.bool)
        self.assertEqual(int(b.valid_mask().sum()), 8 * 30 - 20)
        self.assertEqual(tuple(b.prob.shape), (8, 6))
        self.assertEqual(scene_metadata(self.dir / "s.safetensors")["seed"], "7")

    def test_select_repacks_lanes(self):
        b = load_scenes(FIXTURES / "argo1.scenes.safetensors")
        sub = b.select([5, 0, 6])
        o = b.lane_offsets
        n5, n0 = int(o[6] - o[5]), int(o[1] - o[0])
        self.assertEqual(sub.lane_offsets.tolist(), [0, n5, n5 + n0, n5 + n0], "scene 6 adds no lane point")
        self.assertTrue(torch.equal(sub.lane_positions[: int(o[6] - o[5])], b.lane_positions[o[5] : o[6]]))
        self.assertTrue(torch.equal(sub.traj[1], b.traj[0]))
        self.assertTrue(torch.equal(sub.gt[0], b.gt[5]))

    def test_minibatches_cover_every_scene_once(self):
        b = load_scenes(FIXTURES / "argo1.scenes.safetensors")
        g = torch.Generator().manual_seed(3)
        seen = []
        for mb in b.minibatches(3, generator=g):
            self.assertLessEqual(mb.scenes, 3)
            for s in range(mb.scenes):
                match = [i for i in range(8) if torch.equal(b.embed[i], mb.embed[s])]
                seen.extend(match)
        self.assertEqual(sorted(seen), list(range(8)))

    def test_errors_name_the_tensor(self):
        cases = {
            "missing": ({k: v for k, v in self.tensors.items() if k != "embed"}, "'embed': missing"),
            "shape": ({**self.tensors, "agent_heading": torch.zeros(7)}, "'agent_heading': shape [7]"),
            "dtype": ({**self.tensors, "lane_vectors": self.tensors["lane_vectors"].double()}, "'lane_vectors': dtype"),
            "flag": ({**self.tensors, "lane_turn_direction": torch.full_like(self.tensors["lane_turn_direction"], 3)},
                     "'lane_turn_direction': holds 3"),
            "offsets": ({**self.tensors, "lane_offsets": torch.zeros(9, dtype=torch.int64)}, "'lane_offsets'"),
            "valid": ({**self.tensors, "gt_valid": torch.full((8, 30), 2, dtype=torch.uint8)}, "'gt_valid'"),
            "nan": ({**self.tensors, "gt": torch.full((8, 30, 2), float("nan"))}, "'gt': holds a value"),
        }
        for label, (tensors, message) in cases.items():
            path = self.write(tensors, f"{label}.safetensors")
            with self.assertRaises(SceneFileError, msg=label) as ctx:
                load_scenes(path)
            self.assertIn(message, str(ctx.exception), label)
            self.assertIn(str(path), str(ctx.exception))
        not_a_file = self.dir / "junk.safetensors"
        not_a_file.write_bytes(b"not safetensors")
        with self.assertRaises(SceneFileError):
            load_scenes(not_a_file)


if __name__ == "__main__":
    unittest.main()
