"""What `refine` and the writers accept: numpy arrays and PyTorch tensors give the same result;
non-contiguous arrays and other float or integer widths are converted; a wrong dtype, a missing
tensor, a wrong shape or NaN is a ValueError naming the tensor, and nothing is written."""

from __future__ import annotations

import numpy as np
import pytest

import smartrefine as sr
from conftest import AV2_DATA, FIXTURES, assert_same_outputs, engine, read_safetensors

WEIGHTS = FIXTURES / "argo1.weights.safetensors"
SCENES = FIXTURES / "argo1.scenes.safetensors"


@pytest.fixture(scope="module")
def scenes():
    return sr.load_scenes(SCENES)


@pytest.fixture(scope="module")
def reference(scenes):
    return engine(WEIGHTS).refine(scenes, fixed=True)


def refine(scenes, **options):
    return engine(WEIGHTS).refine(scenes, fixed=True, **options)


def test_torch_tensors_give_the_numpy_result(scenes, reference):
    torch = pytest.importorskip("torch")
    tensors = {k: torch.from_numpy(v) if isinstance(v, np.ndarray) else v for k, v in scenes.items()}
    assert_same_outputs(refine(tensors), reference, "torch")
    # A tensor that requires grad, a non-contiguous one, float64 and int32/bool flags.
    t = dict(tensors)
    t["embed"] = tensors["embed"].clone().requires_grad_(True)
    t["traj"] = tensors["traj"].transpose(0, 1).contiguous().transpose(0, 1)
    assert not t["traj"].is_contiguous()
    t["agent_origin"] = tensors["agent_origin"].double()
    t["lane_is_intersection"] = tensors["lane_is_intersection"].bool()
    t["lane_turn_direction"] = tensors["lane_turn_direction"].int()
    t["lane_offsets"] = tensors["lane_offsets"].int()
    assert_same_outputs(refine(t), reference, "torch, converted")


def test_non_contiguous_and_other_widths_are_converted(scenes, reference):
    s = dict(scenes)
    s["traj"] = np.asfortranarray(scenes["traj"])
    s["embed"] = np.repeat(scenes["embed"], 2, axis=2)[:, :, ::2]
    s["lane_positions"] = scenes["lane_positions"].astype(np.float64)
    s["lane_vectors"] = np.ascontiguousarray(scenes["lane_vectors"].T).T
    s["lane_traffic_control"] = scenes["lane_traffic_control"].astype(np.int64)
    s["lane_offsets"] = scenes["lane_offsets"].astype(np.uint32)
    s["agent_heading"] = scenes["agent_heading"].tolist()
    assert not s["traj"].flags.c_contiguous and not s["embed"].flags.c_contiguous
    assert_same_outputs(refine(s), reference, "converted")


def message(excinfo) -> str:
    return str(excinfo.value)


@pytest.mark.parametrize(
    "tensor,change,words",
    [
        ("embed", None, ["scenes: tensor `embed`: missing"]),
        ("lane_offsets", None, ["`lane_offsets`: missing"]),
        ("traj", lambda a: a[:, :, :, :1], ["`traj`", "shape [8, 6, 30, 1]"]),
        ("agent_origin", lambda a: a[:4], ["`agent_origin`", "shape [4, 2]"]),
        ("lane_vectors", lambda a: a[:-1], ["`lane_vectors`", "expected [3210, 2]"]),
        ("embed", lambda a: np.where(np.arange(a.size).reshape(a.shape) == 77, np.nan, a),
         ["`embed`", "element 77 is NaN"]),
        ("lane_positions", lambda a: np.full_like(a, np.inf), ["`lane_positions`", "inf"]),
        ("traj", lambda a: a.astype(np.int32), ["`traj`", "dtype int32", "float32"]),
        ("lane_turn_direction", lambda a: a.astype(np.float32), ["`lane_turn_direction`", "dtype float32"]),
        ("lane_turn_direction", lambda a: np.full_like(a, 3), ["`lane_turn_direction`", "at most 2"]),
        ("lane_is_intersection", lambda a: np.full(a.shape, -1), ["`lane_is_intersection`", "element 0 is -1"]),
        ("lane_offsets", lambda a: a[::-1].copy(), ["`lane_offsets`"]),
        ("gt", lambda a: a[:, :10], ["`gt`", "shape [8, 10, 2]"]),
        ("prob", lambda a: np.full((8, 6), -1.0, np.float32), ["`prob`", "expected >= 0"]),
        ("traj", lambda a: a.astype(object), ["`traj`", "dtype object"]),
        ("traj", lambda a: [[1.0, 2.0], [3.0]], ["`traj`", "cannot be read as an array"]),
    ],
)
def test_bad_input_is_a_value_error_naming_the_tensor(scenes, tmp_path, tensor, change, words):
    s = dict(scenes)
    if change is None:
        del s[tensor]
    else:
        s[tensor] = change(scenes[tensor] if tensor in scenes else None)
    with pytest.raises(ValueError) as e:
        refine(s)
    for w in words:
        assert w in message(e), message(e)
    # The writers check the same way and write nothing.
    with pytest.raises(ValueError):
        sr.save_scenes(s, tmp_path / "bad.safetensors")
    with pytest.raises(ValueError):
        sr.evaluate(s)
    assert list(tmp_path.iterdir()) == []


def test_a_gpu_tensor_is_refused_by_name(scenes):
    class OnDevice:
        """A DLPack tensor in CUDA memory (device type 2)."""

        device = "cuda:0"

        def __dlpack_device__(self):
            return (2, 0)

    s = dict(scenes, traj=OnDevice())
    with pytest.raises(ValueError, match=r"tensor `traj`: is on cuda:0, not in CPU memory"):
        refine(s)


def test_options_are_checked(scenes):
    e = engine(WEIGHTS)
    for options, words in [
        ({"max_iterations": 9}, "max_iterations 9 exceeds the 5"),
        ({"budget": -1.0}, "budget -1: the budget must be a finite number"),
        ({"budget": float("nan")}, "budget NaN"),
        ({"score_reduce": "median"}, "unknown score reduction `median`"),
        ({"budget_split": "lazy"}, "unknown budget split `lazy`"),
        ({"stop_rule": "rise"}, "unknown stop rule `rise`"),
        ({"stop_rule": "plateau:-1"}, "margin must be a finite score difference"),
    ]:
        with pytest.raises(ValueError, match=words):
            e.refine(scenes, **options)
    with pytest.raises(ValueError, match="unknown device `tpu`"):
        sr.Engine(WEIGHTS, device="tpu")
    with pytest.raises(TypeError, match="dict of arrays"):
        e.refine([1, 2, 3])


def test_weights_from_a_dict_of_arrays(scenes, reference):
    arrays, _ = read_safetensors(WEIGHTS)
    meta = {"r_lo": 2, "r_hi": 10, "radius_decay": 0.8}
    prefixed = {"target_encoder." + k: v for k, v in arrays.items()}
    for weights in (arrays, prefixed):
        e = sr.Engine(weights, device="cpu", metadata=meta)
        assert e.config["segments"] == 2 and e.config["future_steps"] == 30
        assert_same_outputs(e.refine(scenes, fixed=True), reference, "weights dict")
    try:
        import torch
    except ImportError:
        torch = None
    if torch is not None:  # a PyTorch state_dict, as the official model's `state_dict()` gives it
        state = {k: torch.from_numpy(v) for k, v in prefixed.items()}
        e = sr.Engine(state, device="cpu", metadata=meta)
        assert_same_outputs(e.refine(scenes, fixed=True), reference, "state_dict")
    bad = dict(arrays)
    del bad["target_al_encoder.1.lin_q.weight"]
    with pytest.raises(ValueError, match=r"weights: tensor `target_al_encoder.1.lin_q.weight`: missing"):
        sr.Engine(bad, device="cpu")
    bad = dict(arrays, pos_embed=arrays["pos_embed"][:, :, :32])
    with pytest.raises(ValueError, match=r"tensor `pos_embed`: shape \[6, 1, 32\]"):
        sr.Engine(bad, device="cpu")
    with pytest.raises(FileNotFoundError, match="nothing.safetensors"):
        sr.Engine(FIXTURES / "nothing.safetensors")


def test_writers_write_nothing_on_bad_input(scenes, reference, tmp_path):
    out = dict(reference, traj=reference["traj"][:, :, :5])
    with pytest.raises(ValueError, match="outputs: tensor `scale`"):
        sr.save_outputs(out, tmp_path / "out.safetensors")
    with pytest.raises(ValueError, match="outputs: tensor `iterations`: missing"):
        sr.save_outputs({k: v for k, v in reference.items() if k != "iterations"}, tmp_path / "o.safetensors")
    av2 = sr.read_av2(AV2_DATA)
    bad = dict(av2, traj=np.full_like(av2["traj"], np.nan))
    with pytest.raises(ValueError, match="`traj`: element 0 is NaN"):
        sr.write_submission(bad, None, tmp_path / "sub.parquet")
    with pytest.raises(ValueError, match="no scene identities"):
        sr.write_submission(scenes, reference, tmp_path / "sub.parquet")
    with pytest.raises(ValueError, match=r"outputs: holds A = 8 agents, K = 6, T = 30, but the scene batch has A = 2"):
        sr.write_submission(av2, reference, tmp_path / "sub.parquet")
    assert list(tmp_path.iterdir()) == []


def test_an_empty_batch(scenes):
    empty = {k: v[:0] for k, v in scenes.items() if isinstance(v, np.ndarray)}
    empty["lane_offsets"] = np.zeros(1, np.int64)
    out = refine(empty)
    assert out["traj"].shape == (0, 6, 30, 2) and out["edges"].shape == (0, 5, 2, 6)


def test_stop_rules(scenes):
    e = engine(WEIGHTS)
    default = e.refine(scenes)
    named = e.refine(scenes, stop_rule=sr.DEFAULT_STOP)
    assert (default["iterations"] == named["iterations"]).all()
    # Scores lie in [0, 1]: no score rises by 2, so every refined scene stops after one iteration.
    once = e.refine(scenes, stop_rule="plateau:2")
    assert set(once["iterations"].tolist()) <= {0, 1}
    assert (once["iterations"] <= default["iterations"]).all()
