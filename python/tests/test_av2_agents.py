"""Argoverse 2's scored agents: `read_av2(..., agents="scored")` and `smartrefine av2 --agents
scored` give the same batch (the focal track and the scored tracks valid at step 49, each with its
own proposals), and the multi-agent submission `write_submission` and `smartrefine av2-submit` write
(K worlds per scenario, ordered by the focal agent's probabilities) reads back with the av2 API's
`ChallengeSubmission` as it was written (the test skips where the av2 package is missing)."""

from __future__ import annotations

import numpy as np
import pytest

import smartrefine as sr
from conftest import AV2_DATA
from test_data import assert_same_scenes

# Per scenario (folders in name order), the tracks of `object_category` 3 (first) and 2 with a row
# at timestep 49, as pandas reads them.
TRACKS = {
    "0a0a2bb7-c4f4-44cd-958a-9ee15cb34aca": ["89320", "89205", "89247"],
    "0a1e6f0a-1817-4a98-b02e-db8c9327d151": ["138951", "139344"],
}


def test_read_av2_scored_equals_the_binary(cli, tmp_path):
    path = tmp_path / "cli.scenes.safetensors"
    cli("av2", "--root", AV2_DATA, "--agents", "scored", "--out", path)
    scenes = sr.read_av2(AV2_DATA, agents="scored")
    assert_same_scenes(sr.load_scenes(path), scenes)
    assert scenes["agent_offsets"].tolist() == [0, 3, 5]
    assert [(i["scenario_id"], i["track_id"]) for i in scenes["scene_ids"]] == [
        (s, t) for s, tracks in TRACKS.items() for t in tracks
    ]
    assert scenes["traj"].shape == (5, 6, 60, 2) and scenes["gt"].shape == (5, 60, 2)
    focal = sr.read_av2(AV2_DATA)
    assert "agent_offsets" not in focal
    assert sr.read_av2(AV2_DATA, agents="focal")["traj"].tobytes() == focal["traj"].tobytes()
    assert scenes["traj"][[0, 3]].tobytes() == focal["traj"].tobytes()
    with pytest.raises(ValueError, match="unknown agents `all`"):
        sr.read_av2(AV2_DATA, agents="all")


def world_points(scenes: dict, agent: int, traj: np.ndarray) -> np.ndarray:
    """`traj` [K, T, 2] of `agent` (agent frame) in world coordinates."""
    identity = scenes["scene_ids"][agent]
    origin = scenes["agent_origin"][agent].astype(np.float64)
    heading = np.float64(scenes["agent_heading"][agent])
    cos, sin = np.cos(heading), np.sin(heading)
    x, y = traj[..., 0].astype(np.float64), traj[..., 1].astype(np.float64)
    offset = np.asarray(identity["world_offset"]) + origin
    return np.stack([offset[0] + cos * x - sin * y, offset[1] + sin * x + cos * y], axis=-1)


def test_the_multi_agent_submission_reads_back_with_the_av2_api(cli, tmp_path):
    submission = pytest.importorskip("av2.datasets.motion_forecasting.eval.submission")
    cli_scenes = tmp_path / "cli.scenes.safetensors"
    cli("av2", "--root", AV2_DATA, "--agents", "scored", "--out", cli_scenes)
    cli("av2-submit", "--scenes", cli_scenes, "--out", tmp_path / "cli.parquet")
    scenes = sr.read_av2(AV2_DATA, agents="scored")
    counts = sr.write_submission(scenes, None, tmp_path / "py.parquet")
    assert counts == {"scenarios": 2, "rows": 5 * 6}
    assert (tmp_path / "py.parquet").read_bytes() == (tmp_path / "cli.parquet").read_bytes()

    read = submission.ChallengeSubmission.from_parquet(tmp_path / "py.parquet").predictions
    assert sorted(read) == sorted(TRACKS)
    offsets = scenes["agent_offsets"]
    prob = scenes["prob"].astype(np.float64)
    for s, (scenario, tracks) in enumerate(TRACKS.items()):
        focal = offsets[s]
        p = prob[focal] / prob[focal].sum()
        worlds = sorted(range(6), key=lambda m: -p[m])
        # Equal probabilities written one step apart (the Pittsburgh cyclist has a tie).
        want_p = [p[worlds[0]]]
        for m in worlds[1:]:
            want_p.append(p[m] if p[m] < want_p[-1] else np.nextafter(want_p[-1], 0.0))
        probabilities, trajectories = read[scenario]
        np.testing.assert_allclose(probabilities, want_p, rtol=1e-15, atol=0)
        assert all(np.diff(probabilities) < 0), "distinct: every track's worlds come back as written"
        assert sorted(trajectories) == sorted(tracks)
        for agent, track in zip(range(offsets[s], offsets[s + 1]), tracks):
            want = world_points(scenes, agent, scenes["traj"][agent])[worlds]
            assert trajectories[track].shape == (6, 60, 2)
            np.testing.assert_allclose(trajectories[track], want, rtol=0, atol=1e-9)


def test_a_broken_multi_agent_batch_is_named_and_writes_nothing(tmp_path):
    scenes = sr.read_av2(AV2_DATA, agents="scored")
    ids = [dict(i) for i in scenes["scene_ids"]]
    ids[2]["track_id"] = ids[1]["track_id"]
    with pytest.raises(ValueError, match=f"track {ids[1]['track_id']} is two agents of its scene"):
        sr.write_submission(dict(scenes, scene_ids=ids), None, tmp_path / "sub.parquet")
    assert not (tmp_path / "sub.parquet").exists()
