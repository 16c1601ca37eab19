"""Training end to end on a tiny set, export with metadata, and conversion of a Lightning-layout
checkpoint (written here) into weights that reproduce the official fixture."""

import argparse
import os
import tempfile
import unittest
from pathlib import Path

import torch
from safetensors.torch import save_file

from common import FIXTURES, fixture, outputs, read_safetensors
from smartrefine_train import train
from smartrefine_train.convert_ckpt import convert
from smartrefine_train.weights import load_model


class HyperParameters(dict):
    """Stands for Lightning's attribute dict in a checkpoint written by this test."""


class Trap:
    """An object whose unpickling would make a directory, if the converter ran such code."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.mkdir, (self.path,))


class TrainAndExport(unittest.TestCase):
    def test_tiny_run_exports_engine_weights(self):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            tensors, _ = read_safetensors(FIXTURES / "argo1.scenes.safetensors")
            save_file(tensors, str(tmp / "train.safetensors"), metadata={"seed": "11", "config": "argo1"})
            save_file(tensors, str(tmp / "val.safetensors"), metadata={"seed": "12", "config": "argo1"})
            args = train.arguments([
                "--config", "argo1", "--train", str(tmp / "train.safetensors"), "--val", str(tmp / "val.safetensors"),
                "--out-dir", str(tmp / "run"), "--epochs", "2", "--batch-size", "4", "--log-every", "0",
                "--export", str(tmp / "w.safetensors"), "--meta", "note=test",
            ])
            summary = train.run(args)
            self.assertEqual(summary["steps"], 4)
            self.assertTrue((tmp / "run" / "log.jsonl").exists() and (tmp / "run" / "last.pt").exists())
            model = load_model(tmp / "w.safetensors")
            official, _ = read_safetensors(FIXTURES / "argo1.weights.safetensors")
            exported, meta = read_safetensors(tmp / "w.safetensors")
            self.assertEqual(sorted(exported), sorted(official), "official names, nothing else")
            for name in official:
                self.assertEqual(exported[name].shape, official[name].shape, name)
                self.assertEqual(exported[name].dtype, torch.float32)
            for key, value in {"r_lo": "2", "r_hi": "10", "radius_decay": "0.8", "num_heads": "8",
                               "config": "argo1", "train_seed": "11", "val_seed": "12", "note": "test",
                               "trained": "true", "num_modes": "6"}.items():
                self.assertEqual(meta.get(key), value, key)
            self.assertTrue(meta["commit"])
            best = summary["best"]["val"]["refined"]["min_fde"]
            self.assertAlmostEqual(float(meta["val_refined_min_fde"]), best, places=9)
            self.assertIn("val_backbone_min_fde", meta)
            self.assertEqual(model.config.future_steps, 30)

    def test_interrupted_run_resumes_exactly(self):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            tensors, _ = read_safetensors(FIXTURES / "argo1.scenes.safetensors")
            save_file(tensors, str(tmp / "train.safetensors"), metadata={"seed": "11", "config": "argo1"})
            save_file(tensors, str(tmp / "val.safetensors"), metadata={"seed": "12", "config": "argo1"})

            def arguments(out, *extra):
                return train.arguments([
                    "--config", "argo1", "--train", str(tmp / "train.safetensors"),
                    "--val", str(tmp / "val.safetensors"), "--out-dir", str(tmp / out), "--epochs", "2",
                    "--batch-size", "3", "--log-every", "0", *extra,
                ])

            whole = train.run(arguments("whole", "--val-every", "2"))
            # Stopped inside the first epoch (as an interruption would), then resumed twice.
            first = train.run(arguments("parts", "--val-every", "2", "--max-steps", "2"))
            self.assertTrue(first["stopped_early"])
            self.assertEqual(first["steps"], 2)
            second = train.run(arguments("parts", "--val-every", "2", "--resume", "--max-steps", "4"))
            self.assertEqual(second["steps"], 4)
            third = train.run(arguments("parts", "--val-every", "2", "--resume"))
            self.assertEqual((whole["steps"], third["steps"]), (6, 6))
            a = torch.load(tmp / "whole" / "last.pt", weights_only=True)["state_dict"]
            b = torch.load(tmp / "parts" / "last.pt", weights_only=True)["state_dict"]
            for name in a:
                self.assertTrue(torch.equal(a[name], b[name]), f"{name} differs after resuming")
            self.assertEqual(whole["last"]["val"], third["last"]["val"])
            # Different settings do not resume silently.
            with self.assertRaises(SystemExit):
                train.run(arguments("parts", "--resume", "--lr", "1e-3"))


class ConvertCheckpoint(unittest.TestCase):
    def test_lightning_layout(self):
        model, scenes, _ = fixture("argo1")
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            trap_dir = tmp / "trap"
            state = {"target_encoder." + n: v.clone() for n, v in model.state_dict().items()}
            hyper = HyperParameters(r_lo=2, r_hi=10, refine_num=5, seg_num=2)
            ckpt = {
                "epoch": 31,
                "global_step": 205951,
                "state_dict": state,
                "hyper_parameters": hyper,
                "namespace": argparse.Namespace(lr=5e-4),
                "optimizer_states": [{"state": {0: {"exp_avg": torch.zeros(3)}}}],
                "callbacks": {"trap": Trap(str(trap_dir))},
            }
            torch.save(ckpt, tmp / "official.ckpt")
            with torch.no_grad():
                original = outputs(model(scenes))
            for keep in (False, True):
                out = tmp / f"w{int(keep)}.safetensors"
                info = convert(tmp / "official.ckpt", out, keep_prefix=keep)
                self.assertEqual(info["tensors"], str(len(state)))
                names, meta = read_safetensors(out)
                self.assertEqual(all(n.startswith("target_encoder.") for n in names), keep)
                self.assertEqual((meta["r_lo"], meta["r_hi"], meta["epoch"]), ("2", "10", "31"))
                converted = load_model(out).eval()
                with torch.no_grad():
                    got = outputs(converted(scenes))
                # Lossless: the converted model computes what the model it came from computes, to the
                # bit (the fixture's own values depend on the CPU's summation order; test_parity).
                for name, value in got.items():
                    self.assertTrue(torch.equal(value, original[name]), name)
            self.assertFalse(trap_dir.exists(), "the converter ran code from the checkpoint")

    def test_bad_checkpoints(self):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            torch.save({"state_dict": {"model.x": torch.zeros(1)}}, tmp / "a.ckpt")
            with self.assertRaisesRegex(ValueError, "no tensor named `target_encoder"):
                convert(tmp / "a.ckpt", tmp / "a.safetensors")
            model, _, _ = fixture("argo1")
            state = {"target_encoder." + n: v for n, v in model.state_dict().items() if "pos_embed" not in n}
            torch.save({"state_dict": state}, tmp / "b.ckpt")
            with self.assertRaisesRegex(ValueError, "pos_embed"):
                convert(tmp / "b.ckpt", tmp / "b.safetensors")
            (tmp / "c.ckpt").write_bytes(b"junk")
            with self.assertRaisesRegex(ValueError, "cannot read"):
                convert(tmp / "c.ckpt", tmp / "c.safetensors")
            self.assertFalse((tmp / "a.safetensors").exists())


if __name__ == "__main__":
    unittest.main()
