"""Refining a dataset on a Ray cluster with Ray Data: Argoverse 2 scenario folders -> scene
batches -> one actor per worker, each holding one Engine (the weights load and the GPU pipelines
build once per worker) -> refined outputs -> one submission parquet, rows in folder order, the
same rows `smartrefine av2` + `refine` + `av2-submit` write.

As a function:

    from smartrefine.ray import refine_submission
    refine_submission("/data/av2/val", "weights/av2-lanes.safetensors", "submission.parquet",
                      workers=4)

As a command (without --address it starts a local cluster):

    python -m smartrefine.ray --root /data/av2/val --weights weights/av2-lanes.safetensors \\
        --out submission.parquet [--address ADDR] [--workers N] [--device D] [policy options]

Ray is an optional extra (`pip install ./python[ray]`); nothing else in the package needs it.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Optional, Sequence

import smartrefine as sr


def scenario_folders(root) -> list:
    """The scenario folders under `root` (or `root` itself when it is one), in name order, as
    `smartrefine av2 --root` lists them."""
    root = Path(root)
    if any(root.glob("scenario_*.parquet")):
        return [str(root)]
    folders = sorted(p for p in root.iterdir() if p.is_dir() and any(p.glob("scenario_*.parquet")))
    if not folders:
        raise ValueError(f"{root}: no scenario folders (scenario_<id>.parquet) under it")
    return [str(p) for p in folders]


class _Refiner:
    """A Ray Data actor: one Engine for its lifetime; each batch of folders is read into a scene
    batch (the built-in backbone's proposals), refined, and returned as submission rows."""

    def __init__(self, weights: str, device: str, backbone: str, policy: dict):
        self.engine = sr.Engine(weights, device=device)
        self.backbone = backbone
        self.policy = policy

    def __call__(self, batch: dict):
        import pyarrow as pa
        import pyarrow.parquet as pq

        dirs = [str(d) for d in batch["dir"]]
        try:
            scenes = sr.read_av2(dirs, backbone=self.backbone)
        except ValueError:
            # None of these folders could be read (each is named on the worker's standard error).
            return _schema(pa).empty_table()
        outputs = self.engine.refine(scenes, **self.policy)
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "rows.parquet")
            sr.write_submission(scenes, outputs, path)
            return pq.read_table(path).cast(_schema(pa))


def refine_submission(
    root,
    weights,
    out,
    *,
    address: Optional[str] = None,
    workers: int = 2,
    device: str = "cpu",
    num_gpus: float = 0.0,
    batch_size: int = 64,
    backbone: str = "lanes",
    threshold: Optional[float] = None,
    max_iterations: Optional[int] = None,
    fixed: bool = False,
    score_reduce: Optional[str] = None,
    budget: Optional[float] = None,
    budget_split: Optional[str] = None,
    stop_rule: Optional[str] = None,
) -> dict:
    """Refines every scenario under `root` with `weights` on a Ray cluster and writes one
    submission parquet to `out` (atomically). `address`: the cluster (None: the one already
    initialised, else a local one); `workers` actors, each with `num_gpus` GPUs (set it, and
    `device="gpu"`, where the cluster has GPUs) and one Engine on `device`; `batch_size` folders
    per batch. The policy options are `Engine.refine`'s (None: the engine's defaults); a budget
    is shared within each batch. Returns the scenario and row counts."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    import ray

    folders = scenario_folders(root)
    if not ray.is_initialized():
        if address is None:
            ray.init(num_cpus=max(workers, 1), include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    policy = {"threshold": threshold, "max_iterations": max_iterations, "fixed": fixed,
              "score_reduce": score_reduce, "budget": budget, "budget_split": budget_split,
              "stop_rule": stop_rule}
    policy = {k: v for k, v in policy.items() if v is not None}
    ctx = ray.data.DataContext.get_current()
    ctx.execution_options.preserve_order = True
    rows = ray.data.from_items([{"dir": d} for d in folders]).map_batches(
        _Refiner,
        fn_constructor_kwargs={"weights": str(Path(weights).resolve()), "device": device,
                               "backbone": backbone, "policy": policy},
        batch_size=batch_size,
        concurrency=max(workers, 1),
        num_gpus=num_gpus,
        batch_format="numpy",
    )
    schema = _schema(pa)
    tables = [t.select(schema.names).cast(schema)
              for t in rows.iter_batches(batch_size=None, batch_format="pyarrow") if t.num_rows > 0]
    if not tables:
        raise ValueError(f"{root}: none of the {len(folders)} scenario folders could be read")
    table = pa.concat_tables(tables)
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp{os.getpid()}")
    try:
        pq.write_table(table, tmp, compression="snappy")
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    scenarios = len(set(table.column("scenario_id").to_pylist()))
    return {"scenarios": scenarios, "rows": table.num_rows}


def _schema(pa):
    trajectory = pa.list_(pa.field("element", pa.float64()))
    return pa.schema([("scenario_id", pa.string()), ("track_id", pa.string()),
                      ("probability", pa.float64()), ("predicted_trajectory_x", trajectory),
                      ("predicted_trajectory_y", trajectory)])


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m smartrefine.ray", description=__doc__.split("\n\n")[0])
    p.add_argument("--root", required=True, help="a dataset split: every sub-folder holding a scenario")
    p.add_argument("--weights", required=True)
    p.add_argument("--out", required=True, help="submission file (parquet)")
    p.add_argument("--address", help="a running Ray cluster (default: start a local one)")
    p.add_argument("--workers", type=int, default=2, help="actors, one Engine each")
    p.add_argument("--device", default="cpu", help="cpu, gpu or auto, per actor")
    p.add_argument("--num-gpus", type=float, default=0.0, help="GPUs per actor")
    p.add_argument("--batch-size", type=int, default=64, help="scenario folders per batch")
    p.add_argument("--backbone", default="lanes", choices=["lanes", "kinematic"])
    p.add_argument("--threshold", type=float)
    p.add_argument("--max-iterations", type=int)
    p.add_argument("--fixed", action="store_true")
    p.add_argument("--score-reduce")
    p.add_argument("--budget", type=float)
    p.add_argument("--budget-split")
    p.add_argument("--stop-rule")
    a = p.parse_args(argv)
    try:
        counts = refine_submission(
            a.root, a.weights, a.out, address=a.address, workers=a.workers, device=a.device,
            num_gpus=a.num_gpus, batch_size=a.batch_size, backbone=a.backbone,
            threshold=a.threshold, max_iterations=a.max_iterations, fixed=a.fixed,
            score_reduce=a.score_reduce, budget=a.budget, budget_split=a.budget_split,
            stop_rule=a.stop_rule)
    except (ValueError, OSError) as e:
        print(f"smartrefine.ray: {e}", file=sys.stderr)
        return 2
    print(f"{counts['scenarios']} scenarios, {counts['rows']} rows -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
