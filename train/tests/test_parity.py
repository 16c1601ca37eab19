"""The model reproduces the official fixtures: f32 within 1e-5 + 1e-6 |ref| on every output tensor
(bit-identical on the machine the fixtures were made on; on other CPUs PyTorch's kernels sum in
another order: 1.05e-5 seen on an argo1 trajectory point at -5.9 m, 1.14e-5 on bench32 at 33.7 m,
after five iterations of cumulative offsets), f64 within 1e-4 + 1e-4 |ref|
(the official outputs carry f32 rounding that f64 does not repeat), neighbour counts exact."""

import unittest

import torch

from common import fixture, outputs

F32_ATOL, F32_RTOL = 1e-5, 1e-6
F64_ATOL, F64_RTOL = 1e-4, 1e-4


class OfficialParity(unittest.TestCase):
    def check(self, case: str, dtype: torch.dtype):
        model, scenes, expected = fixture(case)
        model = model.to(dtype)
        with torch.no_grad():
            out = model(scenes.to(dtype))
        got = outputs(out)
        for name, value in got.items():
            ref = expected[name].double()
            err = (value.double() - ref).abs()
            if dtype == torch.float32:
                limit = F32_ATOL + F32_RTOL * ref.abs()
            else:
                limit = F64_ATOL + F64_RTOL * ref.abs()
            worst = int(torch.argmax(err - limit))
            self.assertTrue(
                bool((err <= limit).all()),
                f"{case} {dtype} {name}: |err| {float(err.flatten()[worst]):.3e} at flat index {worst} "
                f"over {float(limit.flatten()[worst]):.3e} (max |err| {float(err.max()):.3e})",
            )
        self.assertEqual(out.edges.shape, expected["edges"].shape)
        self.assertTrue(torch.equal(out.edges.int(), expected["edges"]), f"{case} {dtype}: neighbour counts differ")

    def test_argo1_f32(self):
        self.check("argo1", torch.float32)

    def test_av2_f32(self):
        self.check("av2", torch.float32)

    def test_bench32_f32(self):
        self.check("bench32", torch.float32)

    def test_argo1_f64(self):
        self.check("argo1", torch.float64)

    def test_av2_f64(self):
        self.check("av2", torch.float64)

    def test_scenes_are_independent(self):
        """Each scene refined alone equals the same scene refined in the batch. Checked in f64:
        in f32 the element-wise kernels round a tensor's tail differently, so a scene's last bits
        depend on where its rows sit (about 1 ulp, up to 1.5e-5 on coordinates near 127 m)."""
        model, scenes, _ = fixture("av2")
        model, scenes = model.double(), scenes.to(torch.float64)
        with torch.no_grad():
            whole = outputs(model(scenes))
            for s in (0, 3, 7):
                alone = outputs(model(scenes.select([s])))
                for name, value in alone.items():
                    torch.testing.assert_close(value[0], whole[name][s], atol=1e-10, rtol=0, msg=f"scene {s} {name}")

    def test_few_edges(self):
        """Batches that retrieve 1 or 2 lane points (the per-edge branch) agree with f64."""
        model, scenes, _ = fixture("argo1")
        b = scenes.select([0])
        b.traj[0, 1:] = -b.traj[0, 0]  # the other modes run backwards, far from mode 0's anchors
        heading, origin = float(b.agent_heading[0]), b.agent_origin[0]
        c, s = torch.cos(torch.tensor(heading)), torch.sin(torch.tensor(heading))
        y = b.traj[0, 0, model.config.segment_end(0)]
        anchor = origin + torch.stack((c * y[0] - s * y[1], s * y[0] + c * y[1]))
        self.assertGreater(float(y.norm()), 10.0)
        for keep in (1, 2):
            near = torch.norm(b.lane_positions - anchor, dim=-1).argsort()[:keep]
            few = b.select([0])
            for name in ("lane_positions", "lane_vectors", "lane_is_intersection", "lane_turn_direction",
                         "lane_traffic_control"):
                setattr(few, name, getattr(b, name)[near])
            few.lane_offsets = torch.tensor([0, keep])
            with torch.no_grad():
                f32 = model(few)
                f64 = model.double()(few.to(torch.float64))
                model.float()
            self.assertEqual(int(f32.edges[0, 0, 0].sum()), keep, "iteration 0, segment 0")
            self.assertTrue(torch.equal(f32.edges, f64.edges))
            for name, value in outputs(f64).items():
                torch.testing.assert_close(outputs(f32)[name].double(), value, atol=1e-4, rtol=1e-4, msg=f"{keep} {name}")

    def test_fewer_iterations_are_a_prefix(self):
        model, scenes, expected = fixture("argo1")
        with torch.no_grad():
            out = model(scenes, iterations=2)
        self.assertEqual(len(out.trajs), 3)
        torch.testing.assert_close(out.trajs[-1], expected["traj_iter"][:, 2], atol=F32_ATOL, rtol=F32_RTOL)
        torch.testing.assert_close(out.logits[-1], expected["pi_iter"][:, 1], atol=F32_ATOL, rtol=F32_RTOL)
        self.assertTrue(torch.equal(out.edges.int(), expected["edges"][:, :2]))
        with self.assertRaises(ValueError):
            model(scenes, iterations=6)


if __name__ == "__main__":
    unittest.main()
