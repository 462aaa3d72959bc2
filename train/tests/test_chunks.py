"""Training in chunks: a run stopped by SIGTERM, its full checkpoint and every uncommitted file
deleted, carries on from the committed state alone (tiny model, tiny made-up data, under a minute).

    cd train && python -m unittest tests.test_chunks -v
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import unittest
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from gnac.run_state import (PROGRESS_FILE, WEIGHTS_FILE, StateError, committed_weights, load_state,
                            same_position, save_state)

TRAIN_DIR = Path(__file__).resolve().parents[1]
TINY_CONFIG = {
    "backbone": {"kind": "plain", "channels": [8, 8, 16, 16]}, "output_stride": 16, "aspp_rates": [1, 2],
    "aspp_channels": 16, "low_level_channels": 8, "head_channels": [8], "angle_bins": 12, "input_size": 32,
    "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225], "width_scale": 150.0, "base": 40.0,
    "align_corners": False,
}


def make_tiny_data(root: Path, n_ids: int = 100) -> dict:
    """A Cornell-shaped folder of 224x224 crops: a bright bar on a dark background labelled by one
    rectangle along it; returns a split over its ids."""
    rng = np.random.default_rng(7)
    (root / "crops224" / "images").mkdir(parents=True)
    (root / "crops224" / "labels").mkdir(parents=True)
    (root / "raw").mkdir()
    ids = [f"{100 + i:04d}" for i in range(n_ids)]
    objects = []
    for i, image_id in enumerate(ids):
        img = np.full((224, 224, 3), 30, np.uint8)
        cx, cy = (int(v) for v in rng.integers(70, 154, 2))
        img[cy - 10:cy + 10, cx - 45:cx + 45] = (220, 200, 60)
        Image.fromarray(img).save(root / "crops224" / "images" / f"pcd{image_id}_1.png")
        (root / "crops224" / "labels" / f"pcd{image_id}_1.txt").write_text(
            f"10 {cx - 20} {cy - 8} {cx + 20} {cy + 8}\n")
        objects.append(f"{image_id} {i % 6} bar{i % 6} white")
    (root / "objects.txt").write_text("\n".join(objects) + "\n")
    return {"seed": 1, "kind": "iw", "train": ids[:80], "test": ids[80:]}


class CommittedStateTest(unittest.TestCase):
    """The committed files alone: f16 weights with the progress in their metadata."""

    def test_round_trip_keeps_progress_and_weights_to_f16(self):
        from gnac.config import GnacConfig
        from gnac.model import Gnac
        model = Gnac(GnacConfig.from_dict(TINY_CONFIG))
        progress = {"run": "r", "position": {"epoch": 3, "step": 5}, "samples_seen": 200, "history": [{"epoch": 1}]}
        with tempfile.TemporaryDirectory() as d:
            save_state(Path(d), model.state_dict(), progress)
            tensors, back = load_state(Path(d))
            self.assertTrue(same_position(back, progress))
            self.assertEqual(back["history"], progress["history"])
            self.assertEqual(json.loads((Path(d) / PROGRESS_FILE).read_text())["position"], progress["position"])
            for k, v in model.state_dict().items():
                self.assertEqual(tensors[k].dtype, v.dtype if not v.is_floating_point() else torch.float32, k)
                torch.testing.assert_close(tensors[k], committed_weights({k: v})[k].to(tensors[k].dtype), rtol=0, atol=0)

    def test_a_file_that_is_not_a_state_is_refused(self):
        with tempfile.TemporaryDirectory() as d:
            (Path(d) / WEIGHTS_FILE).write_bytes(b"not safetensors")
            with self.assertRaises(StateError):
                load_state(Path(d))


class ChunkResumeTest(unittest.TestCase):
    """The CI check of the chunk mechanism, end to end through `python -m gnac.train`."""

    def run_train(self, tmp: Path, *extra: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "gnac.train", "--name", "tiny", "--config", str(tmp / "tiny.json"),
               "--data", str(tmp / "data"), "--split", str(tmp / "split.json"), "--select", "last",
               "--epochs", "40", "--milestones", "30", "--val-every", "2", "--batch-size", "4", "--seed", "3",
               "--threads", "1", "--no-pretrained", "--no-bf16", "--warmup-steps", "5", "--lr", "3e-3",
               "--runs-dir", str(tmp / "runs"), "--checkpoint-dir", str(tmp / "checkpoints"),
               "--state-dir", str(tmp / "state"), "--export", str(tmp / "runs" / "w.safetensors"), *extra]
        env = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
        return subprocess.Popen(cmd, cwd=TRAIN_DIR, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                env=env)

    def test_sigterm_then_resume_from_committed_state_alone(self):
        with tempfile.TemporaryDirectory() as d:
            tmp = Path(d)
            split = make_tiny_data(tmp / "data")
            (tmp / "split.json").write_text(json.dumps(split))
            (tmp / "tiny.json").write_text(json.dumps(TINY_CONFIG))

            # chunk 1: a long chunk stopped by SIGTERM once eight epochs have been written
            first = self.run_train(tmp, "--chunk-min", "5")
            lines, t0 = [], time.time()
            for line in first.stdout:
                lines.append(line)
                if line.startswith("epoch 8:"):
                    time.sleep(0.1)  # into the next epoch (20 steps), so the stop is mid-epoch
                    first.send_signal(signal.SIGTERM)
                    t_signal = time.time()
                    break
                self.assertLess(time.time() - t0, 90, "".join(lines))
            out, _ = first.communicate(timeout=60)
            log1 = "".join(lines) + out
            self.assertEqual(first.returncode, 0, log1)
            self.assertLess(time.time() - t_signal, 20, "SIGTERM must write the state at once")
            self.assertIn("chunk done (signal SIGTERM)", log1)
            _, p1 = load_state(tmp / "state")
            self.assertEqual(p1["chunks"][-1]["stop"], "signal SIGTERM")
            self.assertGreaterEqual(p1["position"]["epoch"], 8)
            self.assertEqual(len(p1["history"]), p1["position"]["epoch"])

            # lose everything that would not be committed: the full checkpoint, the run folder
            shutil.rmtree(tmp / "checkpoints")
            shutil.rmtree(tmp / "runs")
            self.assertEqual(sorted(f.name for f in (tmp / "state").iterdir()),
                             ["metrics.csv", PROGRESS_FILE, WEIGHTS_FILE])

            # chunk 2: from the committed state alone, ending by its own clock
            second = self.run_train(tmp, "--chunk-min", "0.35")
            t1 = time.time()
            out, _ = second.communicate(timeout=120)
            self.assertEqual(second.returncode, 0, out)
            self.assertLess(time.time() - t1, 0.35 * 60 + 15, "the chunk must end within its minutes")
            self.assertIn("resuming warm", out)
            _, p2 = load_state(tmp / "state")
            c1, c2 = p2["chunks"]
            self.assertEqual(c2["resumed"], "warm")
            self.assertLessEqual(c2["wall_s"], 0.35 * 60, "the chunk's own clock, from the process start")
            self.assertEqual(c2["from"], p1["position"], "the schedule carries on where it stopped")
            self.assertEqual(p2["history"][: len(p1["history"])], p1["history"], "the history carries on")
            self.assertGreater(p2["samples_seen"], p1["samples_seen"])
            self.assertGreater(c2["steps"], 0, out)
            self.assertEqual(p2["samples_seen"], p1["samples_seen"] + 4 * c2["steps"])
            self.assertIn(c2["stop"], ("chunk time", "schedule end"))
            pos = p2["position"]
            self.assertAlmostEqual(p2["validations"][-1]["epoch"], pos["epoch"] + pos["step"] / p2["steps_per_epoch"],
                                   places=3, msg="a chunk ends validated where it stands")
            # the loss does not jump back: it stays near where chunk 1 ended, far below where it began
            self.assertLess(c1["loss_last"], 0.7 * c1["loss_first"], "the tiny run must learn for this check")
            self.assertLess(c2["loss_first"], c1["loss_last"] + 0.3 * (c1["loss_first"] - c1["loss_last"]),
                            f"chunk 1 {c1['loss_first']:.3f} -> {c1['loss_last']:.3f}, chunk 2 began at "
                            f"{c2['loss_first']:.3f}")
            self.assertTrue((tmp / "runs" / "w.safetensors").is_file(), "the chunk exports its weights")

            # chunk 3: with the full checkpoint at the committed position, it resumes exactly
            third = self.run_train(tmp, "--chunk-min", "0.25")
            out, _ = third.communicate(timeout=120)
            self.assertEqual(third.returncode, 0, out)
            _, p3 = load_state(tmp / "state")
            self.assertEqual(p3["chunks"][-1]["resumed"], "exact", out)
            self.assertEqual(p3["chunks"][-1]["from"], p2["position"])


if __name__ == "__main__":
    unittest.main()
