"""The joint model (docs/joint.md): one-agent scenes are the per-agent model exactly, permuting a
scene's agents permutes the outputs, the joint fixture is reproduced (f32 and f64, t* exact), the
best-world loss against a scene-by-scene transcription, the joint metrics against the av2 API's
numbers (tests/fixtures/joint_metrics.json), multi-agent scene files, joint weight files."""

import json
import math
import tempfile
import unittest
from pathlib import Path

import torch
from safetensors.torch import save_file

from common import FIXTURES, fixture, outputs, read_safetensors
from smartrefine_train.data import SceneBatch, SceneFileError, load_scenes
from smartrefine_train.joint import (MAX_JOINT_AGENTS, JointModel, joint_from_official, joint_loss, joint_metrics,
                                     load_joint, pair_list, save_joint)
from smartrefine_train.losses import laplace_nll, refinement_loss
from smartrefine_train.weights import load_model

ATOL, RTOL = 5e-4, 1e-4


def grouped(scenes: SceneBatch, sizes) -> SceneBatch:
    """The one-agent scenes of `scenes` grouped into scenes of `sizes` agents (each group's lanes:
    its first agent's scene's), as tests/common's `grouped` does for the engine."""
    offsets = torch.tensor([0] + list(torch.tensor(sizes).cumsum(0).tolist()))
    firsts = offsets[:-1]
    lanes = scenes.select(firsts)
    return SceneBatch(
        traj=scenes.traj[: offsets[-1]], embed=scenes.embed[: offsets[-1]],
        agent_origin=scenes.agent_origin[: offsets[-1]], agent_heading=scenes.agent_heading[: offsets[-1]],
        lane_positions=lanes.lane_positions, lane_vectors=lanes.lane_vectors,
        lane_is_intersection=lanes.lane_is_intersection, lane_turn_direction=lanes.lane_turn_direction,
        lane_traffic_control=lanes.lane_traffic_control, lane_offsets=lanes.lane_offsets,
        gt=scenes.gt[: offsets[-1]], agent_offsets=offsets,
    )


def joint_fixture():
    model = load_model(FIXTURES / "joint.weights.safetensors").eval()
    scenes = load_scenes(FIXTURES / "joint.scenes.safetensors")
    expected, _ = read_safetensors(FIXTURES / "joint.expected.safetensors")
    return model, scenes, expected


class JointModelTests(unittest.TestCase):
    def test_one_agent_scenes_are_the_per_agent_model(self):
        """With a non-zero interaction, a batch of one-agent scenes gives the official outputs bit for bit."""
        official, scenes, _ = fixture("av2")
        joint = joint_from_official(official, zero_interaction=False).eval()
        self.assertGreater(float(joint.interact_encoder[0].out_proj.weight.detach().abs().sum()), 0.0)
        with torch.no_grad():
            a, b = outputs(official(scenes)), outputs(joint(scenes))
        for name in a:
            self.assertTrue(torch.equal(a[name], b[name]), name)

    def test_zero_interaction_is_the_per_agent_model_on_multi_agent_scenes(self):
        official, scenes, _ = fixture("av2")
        official = official.double()
        batch = grouped(scenes.to(torch.float64), [3, 1, 4])
        joint = joint_from_official(official, zero_interaction=True).double().eval()
        with torch.no_grad():
            a, b = outputs(official(batch)), outputs(joint(batch))
        for name in a:
            torch.testing.assert_close(b[name], a[name], atol=1e-10, rtol=0, msg=name)

    def test_interaction_matters(self):
        model, scenes, _ = joint_fixture()
        plain = JointModel(model.config)
        plain.load_state_dict(model.state_dict())
        for block in plain.interact_encoder:
            block.out_proj.weight.data.zero_()
        batch = scenes.select([2])
        with torch.no_grad():
            moved = (model(batch).trajs[-1] - plain.eval()(batch).trajs[-1]).abs().max()
        self.assertGreater(float(moved), 0.1)

    def test_permuting_agents_permutes_outputs(self):
        model, scenes, _ = joint_fixture()
        model = model.double()
        batch = scenes.select([2]).to(torch.float64)  # 8 agents
        perm = torch.tensor([5, 2, 7, 0, 1, 6, 3, 4])
        permuted = SceneBatch(**{**batch.__dict__, **{n: getattr(batch, n)[perm] for n in
                                                      ("traj", "embed", "agent_origin", "agent_heading", "gt")}})
        with torch.no_grad():
            a, b = outputs(model(batch)), outputs(model(permuted))
        for name in a:
            torch.testing.assert_close(b[name], a[name][perm], atol=1e-9, rtol=1e-9, msg=name)

    def test_scene_size_limit(self):
        model, scenes, _ = joint_fixture()
        big = grouped(fixture("av2")[1], [1])
        many = MAX_JOINT_AGENTS + 1
        crowd = SceneBatch(**{**big.__dict__, **{n: getattr(big, n).repeat_interleave(many, 0) for n in
                                                 ("traj", "embed", "agent_origin", "agent_heading", "gt")},
                              "agent_offsets": torch.tensor([0, many])})
        with self.assertRaisesRegex(ValueError, f"scene 0 has {many} agents"):
            model(crowd, iterations=1)

    def test_pair_order(self):
        a, b = pair_list(torch.tensor([0, 1, 4]))
        self.assertEqual(a.tolist(), [1, 1, 2, 2, 3, 3])
        self.assertEqual(b.tolist(), [2, 3, 1, 3, 1, 2])


class JointFixture(unittest.TestCase):
    def check(self, dtype):
        model, scenes, expected = joint_fixture()
        with torch.no_grad():
            out = model.to(dtype)(scenes.to(dtype))
        got = outputs(out)
        for name, value in got.items():
            ref = expected[name].double()
            err = (value.double() - ref).abs()
            limit = ATOL + RTOL * ref.abs()
            self.assertTrue(bool((err <= limit).all()), f"{dtype} {name}: max |err| {float(err.max()):.3e}")
        self.assertTrue(torch.equal(out.edges.int(), expected["edges"]), "neighbour counts")
        self.assertTrue(torch.equal(out.closest.int(), expected["closest"]), "t* of the pairs")

    def test_f32(self):
        self.check(torch.float32)

    def test_f64(self):
        self.check(torch.float64)

    def test_fixture_layout(self):
        _, scenes, expected = joint_fixture()
        self.assertEqual(scenes.agent_offsets.tolist(), [0, 1, 3, 11, 41])
        self.assertEqual(tuple(expected["closest"].shape), (5, 4, 6, 2 + 56 + 870))
        self.assertTrue(bool((expected["closest"] >= 0).all() and (expected["closest"] < 15).all()))
        # t* is symmetric in a and b.
        a, b = pair_list(scenes.agent_offsets)
        index = {(int(x), int(y)): p for p, (x, y) in enumerate(zip(a, b))}
        swap = torch.tensor([index[(int(y), int(x))] for x, y in zip(a, b)])
        self.assertTrue(torch.equal(expected["closest"], expected["closest"][..., swap]))


def transcribed_world_loss(out, batch):
    """The best-world terms of `joint_loss`, scene by scene and agent by agent in plain loops."""
    valid = batch.valid_mask()
    offsets = batch.agent_offsets.tolist()
    trajs = [out.trajs[0]]
    for o in out.offsets:
        trajs.append(trajs[-1] + o)
    worlds, errors = [], []
    for y in trajs:
        w_i, e_i = [], []
        for s in range(len(offsets) - 1):
            agents = range(offsets[s], offsets[s + 1])
            err = [[sum(float(torch.norm(y[a, k, t] - batch.gt[a, t])) for t in range(y.shape[2]) if valid[a, t])
                    for k in range(y.shape[1])] for a in agents]
            totals = [sum(e[k] for e in err) for k in range(y.shape[1])]
            w = min(range(len(totals)), key=lambda k: totals[k])
            for i, a in enumerate(agents):
                w_i.append(w)
                e_i.append(err[i][w])
        worlds.append(w_i)
        errors.append(e_i)
    agents = batch.agents
    score = 0.0
    for i in range(len(trajs)):
        for a in range(agents):
            series = [errors[j][a] for j in range(len(trajs))]
            target = min(max((max(series) - errors[i][a]) / (max(series) - min(series) + 1e-6), 0.0), 1.0)
            score += abs(float(out.scores[i][a, worlds[i][a]]) - target) / agents
    score /= len(trajs)
    regression = 0.0
    for i in range(1, len(trajs)):
        locs, scales, gts = [], [], []
        for a in range(agents):
            w = worlds[i][a]
            locs.append(trajs[i][a, w][valid[a]])
            scales.append(out.scales[i - 1][a, w][valid[a]])
            gts.append(batch.gt[a][valid[a]])
        regression += float(laplace_nll(torch.cat(locs), torch.cat(scales), torch.cat(gts)))
    return regression / (len(trajs) - 1), score


class JointLoss(unittest.TestCase):
    def test_against_transcription(self):
        model, scenes, _ = joint_fixture()
        model = model.double()
        batch = scenes.select([1, 2]).to(torch.float64)
        batch.gt_valid = torch.ones(batch.agents, batch.steps, dtype=torch.bool)
        batch.gt_valid[3, 40:] = False
        with torch.no_grad():
            out = model(batch, iterations=2)
        loss = joint_loss(out, batch, world_weight=0.5, smooth_weight=0.2, segments=4, boundary_weight=10.0)
        regression, score = transcribed_world_loss(out, batch)
        self.assertAlmostEqual(float(loss.world_regression), regression, places=9)
        self.assertAlmostEqual(float(loss.world_score), score, places=9)
        official = refinement_loss(out, batch.gt, batch.gt_valid, smooth_weight=0.2, segments=4, boundary_weight=10.0)
        self.assertAlmostEqual(float(loss.total), float(official.total) + 0.5 * (regression + 0.01 * score), places=9)

    def test_best_world_is_not_each_agents_best_mode(self):
        """The best world minimises the scene's summed error, not each agent's own."""
        from smartrefine_train.joint import best_worlds

        error = torch.tensor([[1.0, 2.0, 9.0], [9.0, 1.5, 1.0], [5.0, 5.0, 5.0], [0.0, 3.0, 3.0]])
        scene = torch.tensor([0, 0, 1, 1])
        self.assertEqual(error[:2].argmin(-1).tolist(), [0, 2])
        self.assertEqual(best_worlds(error, scene, 2).tolist(), [1, 0])


class JointMetrics(unittest.TestCase):
    def test_against_the_av2_api(self):
        data = json.loads((FIXTURES / "joint_metrics.json").read_text())
        k, t = data["modes"], data["steps"]
        a = len(data["agent_heading"])
        batch = SceneBatch(
            traj=torch.tensor(data["traj"]).view(a, k, t, 2), embed=torch.zeros(a, k, 1),
            agent_origin=torch.tensor(data["agent_origin"]).view(a, 2), agent_heading=torch.tensor(data["agent_heading"]),
            lane_positions=torch.zeros(0, 2), lane_vectors=torch.zeros(0, 2),
            lane_is_intersection=torch.zeros(0, dtype=torch.long), lane_turn_direction=torch.zeros(0, dtype=torch.long),
            lane_traffic_control=torch.zeros(0, dtype=torch.long),
            lane_offsets=torch.zeros(len(data["agent_offsets"]), dtype=torch.long),
            gt=torch.tensor(data["gt"]).view(a, t, 2), gt_valid=torch.tensor(data["gt_valid"]).view(a, t).bool(),
            agent_offsets=torch.tensor(data["agent_offsets"]),
        )
        got = joint_metrics(batch.traj, batch)
        want = data["metrics"]
        self.assertEqual((got["scenes"], got["agents"]), (want["scenes"], want["agents"]))
        for ours, theirs in (("avg_min_fde", "avg_min_fde"), ("avg_min_ade", "avg_min_ade"),
                             ("actor_miss_rate", "actor_miss_rate"), ("collision_rate", "actor_collision_rate")):
            self.assertAlmostEqual(got[ours], want[theirs], places=5, msg=ours)


class MultiAgentFiles(unittest.TestCase):
    def setUp(self):
        self.tmp = tempfile.TemporaryDirectory()
        self.dir = Path(self.tmp.name)
        self.tensors, _ = read_safetensors(FIXTURES / "joint.scenes.safetensors")

    def tearDown(self):
        self.tmp.cleanup()

    def test_select_keeps_whole_scenes(self):
        scenes = load_scenes(FIXTURES / "joint.scenes.safetensors")
        sub = scenes.select([3, 1])
        self.assertEqual(sub.agent_offsets.tolist(), [0, 30, 32])
        self.assertTrue(torch.equal(sub.traj[30:], scenes.traj[1:3]))
        o = scenes.lane_offsets
        self.assertTrue(torch.equal(sub.lane_positions[: int(o[4] - o[3])], scenes.lane_positions[o[3]:o[4]]))
        self.assertEqual([len(b.traj) for b in scenes.minibatches(3, shuffle=False)], [11, 30])
        view = sub.per_agent()
        self.assertEqual(view.lane_offsets.shape[0], 33)
        self.assertIsNone(view.agent_offsets)

    def test_bad_agent_offsets(self):
        for offsets, problem in (([0, 1, 1, 41], "rise strictly"), ([0, 1, 3, 40], "rise strictly")):
            t = {**self.tensors, "agent_offsets": torch.tensor(offsets)}
            path = self.dir / "bad.safetensors"
            save_file(t, str(path))
            with self.assertRaisesRegex(SceneFileError, "agent_offsets.*" + problem):
                load_scenes(path)
        t = {**self.tensors, "agent_offsets": torch.tensor([0, 3, 41])}
        save_file(t, str(self.dir / "lanes.safetensors"))
        with self.assertRaisesRegex(SceneFileError, "lane_offsets"):
            load_scenes(self.dir / "lanes.safetensors")


class JointWeights(unittest.TestCase):
    def test_round_trip(self):
        model, scenes, _ = joint_fixture()
        self.assertIsInstance(model, JointModel)
        self.assertEqual(sum(p.numel() for p in model.parameters()), 514_558)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "j.safetensors"
            save_joint(model, path, {"note": "x"})
            again = load_joint(path).eval()
            _, meta = read_safetensors(path)
        self.assertEqual(meta["model"], "joint")
        batch = scenes.select([1])
        with torch.no_grad():
            self.assertTrue(torch.equal(model(batch).trajs[-1], again(batch).trajs[-1]))

    def test_official_file_is_not_joint(self):
        with self.assertRaisesRegex(ValueError, "model = joint"):
            load_joint(FIXTURES / "av2.weights.safetensors")


if __name__ == "__main__":
    unittest.main()
