"""Sizes from weight shapes, the anchor index rule and the radius rule."""

import unittest

import torch

from common import FIXTURES, read_safetensors
from smartrefine_train.config import RefineConfig, format_number
from smartrefine_train.model import RefinementModel


class Config(unittest.TestCase):
    def test_anchor_steps_match_the_official_indices_for_t30(self):
        official = {1: [-1], 2: [-16, -1], 3: [-21, -11, -1], 5: [-25, -19, -13, -7, -1], 6: [-26, -21, -16, -11, -6, -1]}
        for n, idx in official.items():
            c = RefineConfig(future_steps=30, segments=n)
            self.assertEqual([c.segment_end(s) - 30 for s in range(n)], idx)

    def test_av2_anchors(self):
        c = RefineConfig.preset("av2")
        self.assertEqual([c.segment_end(s) for s in range(4)], [14, 29, 44, 59])

    def test_radius_factors_are_the_official_constants(self):
        c = RefineConfig()
        self.assertEqual([c.radius_factor(i) for i in range(5)], [0.8, 0.8 * 1 / 2, 0.8 * 1 / 4, 0.8 * 1 / 8, 0.8 * 1 / 16])

    def test_sizes_from_fixture_shapes(self):
        for case, (t, n) in {"argo1": (30, 2), "av2": (60, 4)}.items():
            state, meta = read_safetensors(FIXTURES / f"{case}.weights.safetensors")
            c = RefineConfig.from_state_dict(state, meta)
            self.assertEqual((c.future_steps, c.segments, c.iterations, c.embed_dim), (t, n, 5, 128))
            self.assertEqual((c.r_lo, c.r_hi, c.radius_decay), (2.0, 10.0, 0.8))
            model = RefinementModel(c)
            self.assertEqual(sorted(model.state_dict()), sorted(state), "official names exactly")
            for name, value in model.state_dict().items():
                self.assertEqual(value.shape, state[name].shape, name)

    def test_bad_configs_are_refused(self):
        for kwargs in ({"future_steps": 30, "segments": 4}, {"future_steps": 4, "segments": 4},
                       {"num_heads": 7}, {"r_lo": 5.0, "r_hi": 2.0}, {"iterations": 0}):
            with self.assertRaises(ValueError, msg=str(kwargs)):
                RefineConfig(**kwargs)
        with self.assertRaisesRegex(ValueError, "unknown config"):
            RefineConfig.preset("nuscenes")

    def test_metadata_text(self):
        self.assertEqual(RefineConfig().metadata(), {"r_lo": "2", "r_hi": "10", "radius_decay": "0.8", "num_heads": "8"})
        self.assertEqual(format_number(0.25), "0.25")

    def test_initialisation(self):
        torch.manual_seed(0)
        m = RefinementModel(RefineConfig())
        self.assertTrue(bool((m.pos_embed == 0).all()))
        self.assertTrue(bool((m.target_al_encoder[0].norm1.weight == 1).all()))
        w = m.refine_score_decoder[0].weight_hh_l0
        for gate in w.chunk(3, 0):
            torch.testing.assert_close(gate @ gate.t(), torch.eye(64), atol=1e-5, rtol=0)
        self.assertLess(float(m.target_al_encoder[0].turn_direction_embed.detach().std()), 0.05)


if __name__ == "__main__":
    unittest.main()
