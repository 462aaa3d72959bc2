"""Checks of the PyTorch twin against docs/model.md and of the data/metric code.

    cd train && python -m unittest discover -s tests -v
"""

from __future__ import annotations

import csv
import json
import math
import re
import tempfile
import unittest
from pathlib import Path

import numpy as np
import torch

from gnac.augment import Similarity
from gnac.config import BackboneConfig, GnacConfig
from gnac.data import REPO_ROOT, parse_crop_labels, parse_raw_labels
from gnac.decode import Grasp, decode_top1, refine_bin
from gnac.export import (calibrate_batch_norm, export, folded_tensors, identity_running_var,
                         load_folded, read_folded)
from gnac.geometry import angle_diff, iou, rectangle, triangle
from gnac.evaluate import Accuracy, metrics_line
from gnac.metric import rectangle_correct, triangle_correct, triangle_strict_correct
from gnac.model import ConvUnit, Gnac
from gnac.targets import angle_bin_weights, grasp_maps
from gnac.train import csv_fields, write_csv

torch.set_num_threads(2)


def docs_config_json() -> str:
    text = (REPO_ROOT / "docs" / "model.md").read_text()
    return re.search(r"```json\n(.*?)```", text, re.S).group(1)


def randomise(model: Gnac, seed: int = 0) -> Gnac:
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, ConvUnit):
            n = m.bn.num_features
            m.bn.weight.data = torch.rand(n, generator=g) + 0.5
            m.bn.bias.data = torch.randn(n, generator=g) * 0.1
            m.bn.running_mean = torch.randn(n, generator=g) * 0.1
            m.bn.running_var = torch.rand(n, generator=g) + 0.5
    return model.eval()


class ConfigTest(unittest.TestCase):
    def test_docs_json_round_trips(self):
        text = docs_config_json()
        cfg = GnacConfig.from_json(text)
        self.assertEqual(cfg, GnacConfig())
        self.assertEqual(json.loads(cfg.to_json()), json.loads(text))
        self.assertEqual(GnacConfig.from_json(cfg.to_json()), cfg)

    def test_variants_round_trip(self):
        for cfg in (GnacConfig(aspp_rates=()),
                    GnacConfig(backbone=BackboneConfig("resnet", layers=(3, 4, 23, 3))),
                    GnacConfig(backbone=BackboneConfig("plain", channels=(32, 64, 128, 256)), output_stride=8)):
            self.assertEqual(GnacConfig.from_json(cfg.to_json()), cfg)

    def test_rejects_bad_configs(self):
        with self.assertRaises(ValueError):
            GnacConfig(aspp_rates=(2, 4))
        with self.assertRaises(ValueError):
            GnacConfig(output_stride=32)
        with self.assertRaises(ValueError):
            GnacConfig.from_dict({**GnacConfig().to_dict(), "extra": 1})


class ModelTest(unittest.TestCase):
    def dilations(self, model: Gnac) -> dict[str, tuple[int, int]]:
        return {p: (m.conv.stride[0], m.conv.dilation[0]) for p, m in model.units().items()
                if isinstance(m, ConvUnit) and m.conv.kernel_size[0] == 3}

    def test_mbv2_output_stride_rule(self):
        d16 = self.dilations(Gnac(GnacConfig()))
        self.assertEqual(d16["backbone.blocks.13.depthwise"], (1, 1))
        self.assertEqual([d16[f"backbone.blocks.{i}.depthwise"] for i in (14, 15, 16)], [(1, 2)] * 3)
        self.assertEqual([d16[f"backbone.blocks.{i}.depthwise"][0] for i in (1, 3, 6)], [2, 2, 2])
        d8 = self.dilations(Gnac(GnacConfig(output_stride=8)))
        self.assertEqual(d8["backbone.blocks.6.depthwise"], (1, 1))
        self.assertEqual({d8[f"backbone.blocks.{i}.depthwise"] for i in range(7, 13)}, {(1, 2)})
        self.assertEqual(d8["backbone.blocks.13.depthwise"], (1, 2))
        self.assertEqual({d8[f"backbone.blocks.{i}.depthwise"] for i in (14, 15, 16)}, {(1, 4)})
        for p, m in Gnac(GnacConfig()).units().items():
            if isinstance(m, ConvUnit):
                self.assertEqual(m.conv.padding[0], m.conv.dilation[0] * (m.conv.kernel_size[0] // 2), p)

    def test_resnet_and_plain_output_stride_rule(self):
        cfg = GnacConfig(backbone=BackboneConfig("resnet", layers=(1, 2, 2, 3)))
        m = Gnac(cfg)
        u = m.units()
        self.assertEqual(u["backbone.layer4.0.conv2"].conv.stride[0], 1)
        self.assertEqual(u["backbone.layer4.0.downsample"].conv.stride[0], 1)
        self.assertEqual(u["backbone.layer4.0.conv2"].conv.dilation[0], 1)
        self.assertEqual(u["backbone.layer4.2.conv2"].conv.dilation[0], 2)
        self.assertEqual(u["backbone.layer3.0.conv2"].conv.stride[0], 2)
        u8 = Gnac(cfg.replace(output_stride=8)).units()
        self.assertEqual([u8[f"backbone.layer3.{b}.conv2"].conv.dilation[0] for b in (0, 1)], [1, 2])
        self.assertEqual([u8[f"backbone.layer4.{b}.conv2"].conv.dilation[0] for b in (0, 2)], [2, 4])
        p8 = Gnac(GnacConfig(backbone=BackboneConfig("plain", channels=(8, 8, 8, 8)), output_stride=8)).units()
        self.assertEqual((p8["backbone.group4.0"].conv.stride[0], p8["backbone.group4.0"].conv.dilation[0]), (1, 1))
        self.assertEqual((p8["backbone.group4.1"].conv.dilation[0], p8["backbone.group4.1"].conv.padding[0]), (2, 2))

    def test_shapes_and_tensor_names(self):
        cfg = GnacConfig()
        m = Gnac(cfg).eval()
        with torch.no_grad():
            low, high = m.backbone(torch.zeros(1, 3, 320, 320))
            feats = m.decoder(m.aspp(high), low)
            self.assertEqual(tuple(feats.shape), (1, 304, 80, 80))  # SPEC: 80x80x304 for 320x320
            c, a, w = m(torch.zeros(2, 3, 224, 224))
        self.assertEqual((c.shape, a.shape, w.shape), ((2, 2, 224, 224), (2, 36, 224, 224), (2, 1, 224, 224)))
        names = set(folded_tensors(m))
        for p in ("backbone.stem", "backbone.blocks.0.depthwise", "backbone.blocks.3.expand",
                  "backbone.blocks.16.project", "aspp.branches.0", "aspp.branches.3", "aspp.pool",
                  "aspp.project", "decoder.low_level", "heads.confidence.0", "heads.angle.1",
                  "heads.width.out"):
            self.assertIn(f"{p}.weight", names)
            self.assertIn(f"{p}.bias", names)
        self.assertNotIn("backbone.blocks.0.expand.weight", names)
        self.assertEqual(tuple(folded_tensors(m)["backbone.blocks.3.depthwise.weight"].shape), (144, 1, 3, 3))
        no_aspp = set(folded_tensors(Gnac(GnacConfig(aspp_rates=()))))
        self.assertEqual({n for n in no_aspp if n.startswith("aspp.")}, {"aspp.project.weight", "aspp.project.bias"})

    def test_resnet101_runs(self):
        m = Gnac(GnacConfig(backbone=BackboneConfig("resnet", layers=(3, 4, 23, 3)))).eval()
        with torch.no_grad():
            c, a, w = m(torch.zeros(1, 3, 64, 64))
        self.assertEqual(tuple(a.shape), (1, 36, 64, 64))

    def test_imagenet_weights_match_torchvision(self):
        import torchvision
        from gnac.pretrained import load_imagenet_mobilenet_v2, mobilenet_v2_weights_path
        m = Gnac(GnacConfig()).eval()
        self.assertEqual(load_imagenet_mobilenet_v2(m), 306)
        tv = torchvision.models.mobilenet_v2()
        tv.load_state_dict(torch.load(mobilenet_v2_weights_path(), weights_only=True))
        tv.eval()
        x = torch.randn(1, 3, 96, 96)
        with torch.no_grad():
            ref = tv.features[:14](x)  # up to block 12: unaffected by the output-stride rule
            y = m.backbone.stem(x)
            for b in m.backbone.blocks[:13]:
                y = b(y)
        torch.testing.assert_close(y, ref)


class ExportTest(unittest.TestCase):
    def test_identity_batch_norm_is_exact(self):
        v = identity_running_var(1e-5)
        bn = torch.nn.BatchNorm2d(3).eval()
        bn.running_var.fill_(v)
        bn.bias.data = torch.tensor([0.5, -1.0, 2.0])
        x = torch.randn(2, 3, 5, 5)
        self.assertTrue(torch.equal(bn(x), x + bn.bias.view(1, 3, 1, 1)))

    def test_round_trip(self):
        for cfg in (GnacConfig(input_size=64, aspp_channels=16, head_channels=(8,)),
                    GnacConfig(backbone=BackboneConfig("plain", channels=(8, 8, 16, 16)),
                               output_stride=8, aspp_rates=(), input_size=64, align_corners=True)):
            m = randomise(Gnac(cfg))
            x = torch.randn(1, 3, 64, 64)
            with tempfile.TemporaryDirectory() as d:
                path = Path(d) / "m.safetensors"
                export(m, path, "test", "f32", {"k": 1})
                m2, meta = load_folded(path)
                cfg2, tensors, _ = read_folded(path)
            self.assertEqual(cfg2, cfg)
            self.assertEqual(set(meta), {"trigrasp.config", "trigrasp.model_id", "trigrasp.card"})
            self.assertTrue(all(t.dtype == torch.float32 for t in tensors.values()))
            with torch.no_grad():
                for a, b in zip(m(x), m2(x)):
                    torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)

    def test_calibration_keeps_function_in_train_mode(self):
        cfg = GnacConfig(input_size=64, aspp_channels=16, head_channels=(8,))
        m = randomise(Gnac(cfg, aspp_dropout=0.0))
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "m.safetensors"
            export(m, path, "test", "f32")
            m2, _ = load_folded(path)
        m2.aspp.dropout.p = 0.0  # the only other train/eval difference
        x = torch.randn(8, 3, 64, 64)
        with torch.no_grad():
            ref = m(x)
            calibrate_batch_norm(m2, [x])
            m2.train()
            out = m2(x)  # train mode: batch statistics, which calibration matched
        for a, b in zip(out, ref):
            torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-3)


class GeometryTest(unittest.TestCase):
    def test_triangle_vertices(self):
        t = triangle(10, 20, 0.0, 8, 4)
        np.testing.assert_allclose(t, [[6, 20], [14, 22], [14, 18]])
        t = triangle(0, 0, math.pi / 2, 2, 2)  # theta = 90 deg: pointing up on screen (y down)
        np.testing.assert_allclose(t, [[0, 1], [1, -1], [-1, -1]], atol=1e-12)

    def test_iou(self):
        a = rectangle(0, 0, 0, 2, 2)
        self.assertAlmostEqual(iou(a, a), 1.0)
        self.assertAlmostEqual(iou(a, rectangle(1, 0, 0, 2, 2)), 1 / 3)
        self.assertAlmostEqual(iou(a, rectangle(5, 0, 0, 2, 2)), 0.0)
        self.assertAlmostEqual(iou(a, rectangle(0, 0, math.pi / 4, 2, 2)), (8 * (math.sqrt(2) - 1)) / (8 - 8 * (math.sqrt(2) - 1)))

    def test_angle_diff(self):
        self.assertAlmostEqual(angle_diff(0.1, 2 * math.pi - 0.1), 0.2)
        self.assertAlmostEqual(angle_diff(0.1, math.pi + 0.1, math.pi), 0.0)

    def test_metric_accepts_both_orientations(self):
        gt = np.array([[50.0, 60.0, math.radians(20), 30.0, 15.0]])
        for theta in (math.radians(25), math.radians(200)):
            self.assertTrue(triangle_correct(Grasp(51, 60, theta, 30, 1), gt, 40.0))
            self.assertTrue(rectangle_correct(Grasp(51, 60, theta, 30, 1), gt))
        self.assertFalse(triangle_correct(Grasp(51, 60, math.radians(70), 30, 1), gt, 40.0))
        self.assertFalse(triangle_correct(Grasp(90, 60, math.radians(20), 30, 1), gt, 40.0))

    def test_strict_metric_takes_each_rectangles_jaw(self):
        # a thin label: opening 30 px along x, jaw 4 px; a second, far away, with a wide jaw
        gt = np.array([[50.0, 60.0, 0.0, 30.0, 4.0], [150.0, 60.0, 0.0, 30.0, 40.0]])
        for theta in (0.0, math.pi):  # the label itself, in either orientation
            self.assertTrue(triangle_strict_correct(Grasp(50, 60, theta, 30, 1), gt))
            self.assertTrue(triangle_correct(Grasp(50, 60, theta, 30, 1), gt, None))
        shifted = Grasp(50, 65, 0.0, 30, 1)  # 5 px sideways, across the jaw
        pred40, gt40 = triangle(50, 65, 0.0, 30, 40), triangle(50, 60, 0.0, 30, 40)
        pred4, gt4 = triangle(50, 65, 0.0, 30, 4), triangle(50, 60, 0.0, 30, 4)
        self.assertGreater(iou(pred40, gt40), 0.25)
        self.assertLess(iou(pred4, gt4), 0.25)
        self.assertTrue(triangle_correct(shifted, gt, 40.0))
        self.assertFalse(triangle_strict_correct(shifted, gt))
        # the wide second label, 100 px away, does not make the strict rule take base 40 elsewhere
        self.assertTrue(triangle_strict_correct(Grasp(150, 65, 0.0, 30, 1), gt))
        # the angle and IoU thresholds still apply
        self.assertFalse(triangle_strict_correct(Grasp(50, 60, math.radians(35), 30, 1), gt))
        self.assertFalse(triangle_strict_correct(Grasp(50, 60, 0.0, 30, 1), np.zeros((0, 5))))


class AccuracyTest(unittest.TestCase):
    def test_lines_format(self):
        acc = Accuracy(triangle=300, triangle_strict=268, rectangle=284, n=325)
        self.assertEqual(acc.lines(), ["triangle: 92.31% (300/325)", "triangle strict: 82.46% (268/325)",
                                       "rectangle: 87.38% (284/325)"])
        self.assertEqual(Accuracy().lines(), ["triangle: 0.00% (0/0)", "triangle strict: 0.00% (0/0)",
                                              "rectangle: 0.00% (0/0)"])

    def test_restricted_keeps_every_metric(self):
        g = Grasp(0, 0, 0, 10, 1)
        acc = Accuracy(per_image=[("a", "a_1", True, False, True, g), ("b", "b_1", True, True, False, g),
                                  ("c", "c_1", False, True, True, g)])
        sub = acc.restricted({"a", "b"})
        self.assertEqual((sub.triangle, sub.triangle_strict, sub.rectangle, sub.n), (2, 1, 1, 2))
        self.assertEqual(len(sub.per_image), 2)

    def test_metrics_line(self):
        rules = ("triangle strict = base d = each ground-truth rectangle's jaw size; "
                 "rectangle = parallel-jaw IoU > 0.25 and axis within 30 deg mod pi")
        self.assertEqual(metrics_line(40.0, 40.0), "metrics: triangle = base d 40 px at the network input "
                         "(the model's configured base); " + rules)
        self.assertTrue(metrics_line(18.5, 40.0).startswith("metrics: triangle = base d 18.5 px at the network "
                                                            "input (--base, overriding the model's configured base 40); "))

    def test_metrics_csv_keeps_old_rows(self):
        self.assertEqual(csv_fields(["iw"])[-6:-3], ["triangle_iw", "triangle_strict_iw", "rectangle_iw"])
        old = {"epoch": 1, "steps": 2, "lr": 1e-3, "loss": 1.0, "loss_confidence": 0.5, "loss_angle": 0.3,
               "loss_width": 0.2, "triangle_iw": 50.0, "rectangle_iw": 40.0, "train_s": 1, "val_s": 1,
               "elapsed_s": 2}
        new = {**old, "epoch": 2, "triangle_strict_iw": 30.0}
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "metrics.csv"
            write_csv(path, [old, new], ["iw"])
            with path.open(newline="") as f:
                rows = list(csv.DictReader(f))
        self.assertEqual([r["triangle_strict_iw"] for r in rows], ["", "30.0"])


class DataTest(unittest.TestCase):
    def test_crop_label_angle(self):
        r = parse_crop_labels("1 10 20 40 30\n10 0 0 10 4\n19 0 0 2 2\n")
        np.testing.assert_allclose(r[:, 2], np.radians([-90, 0, 90]))
        np.testing.assert_allclose(r[0, [0, 1, 3, 4]], [25, 25, 30, 10])
        self.assertEqual(parse_crop_labels("").shape, (0, 5))

    def test_raw_labels_nan_crlf(self):
        text = "0 0\r\n10 0\r\n10 5\r\n0 5\r\nNaN NaN\r\n1 1\r\n2 2\r\n3 3\r\n0 10\r\n0 0\r\n5 0\r\n5 10\r\n"
        r = parse_raw_labels(text)
        self.assertEqual(len(r), 2)
        np.testing.assert_allclose(r[0], [5, 2.5, 0, 10, 5])
        np.testing.assert_allclose(r[1], [2.5, 5, math.pi / 2, 10, 5])  # p1->p2 points up on screen

    def test_similarity_rotates_and_mirrors_angles(self):
        rects = np.array([[10.0, 0.0, 0.3, 20.0, 8.0]])
        tf = Similarity.make((0.0, 0.0), 1, scale=2.0, alpha=0.5)
        out = tf.rects(rects)[0]
        self.assertAlmostEqual(out[2], 0.8)
        np.testing.assert_allclose(out[3:], [40, 16])
        # the point (10, 0) rotated by 0.5 rad counter-clockwise on screen goes up (y decreases)
        self.assertLess(out[1], 0.0)
        m = Similarity.make((0.0, 0.0), 1, scale=1.0, mirror=True).rects(rects)[0]
        self.assertAlmostEqual(angle_diff(m[2], math.pi - 0.3, math.pi), 0.0)

    def test_warp_matches_points(self):
        img = np.zeros((50, 60, 3), np.uint8)
        img[10, 20] = 255
        tf = Similarity.make((30.0, 25.0), 41, scale=1.0, alpha=math.pi / 2)
        out = tf.warp(img, 41)
        x, y = tf.points(np.array([20.0, 10.0]))
        self.assertEqual((x, y), (5.0, 30.0))
        self.assertEqual(out[0].argmax().item(), 30 * 41 + 5)
        self.assertAlmostEqual(out[0, 30, 5].item(), 255.0, places=3)

    def test_grasp_maps(self):
        rects = np.array([[30.0, 30.0, 0.0, 30.0, 10.0]])
        conf, angle, width = grasp_maps(rects, 64, 36, 150.0)
        ys, xs = np.nonzero(conf)
        self.assertEqual((xs.min(), xs.max(), ys.min(), ys.max()), (25, 35, 25, 35))
        self.assertEqual(angle[0, 30, 30], 1.0)
        self.assertEqual(angle[18, 30, 30], 1.0)  # theta + pi
        self.assertEqual(angle[:, 30, 30].sum(), 2.0)
        self.assertAlmostEqual(float(width[30, 30]), 0.2, places=6)
        (j0, w0), (j1, w1) = angle_bin_weights(math.radians(15), 36)
        self.assertEqual((j0, j1), (1, 2))
        self.assertAlmostEqual(w0, 0.5)


class DecodeTest(unittest.TestCase):
    def test_parabolic_refinement(self):
        k = 36
        centres = torch.arange(k) * 10.0
        for true in (0.0, 12.5, 355.0):
            d = (centres - true + 180) % 360 - 180
            logits = -(d / 10.0) ** 2
            pos = refine_bin(logits[None])[0] * 10.0
            self.assertAlmostEqual(angle_diff(math.radians(float(pos)), math.radians(true)), 0.0, places=5)

    def test_decode_top1(self):
        conf = torch.full((1, 2, 32, 32), 0.0)
        conf[0, 1, 20, 7] = 10.0
        angle = torch.zeros(1, 36, 32, 32)
        angle[0, 9] = 5.0
        width = torch.full((1, 1, 32, 32), 0.2)
        g = decode_top1(conf, angle, width, 150.0)[0]
        self.assertEqual((g.x, g.y), (7.0, 20.0))
        self.assertAlmostEqual(g.theta, math.pi / 2, places=5)
        self.assertAlmostEqual(g.width, 30.0, places=4)


class AllDataSplitTest(unittest.TestCase):
    """`--split all`: the production model trains on every labelled id and holds nothing out."""

    def test_every_id_trains_and_none_is_held_out(self):
        from gnac.data import all_ids, resolve_data_root
        from gnac.splits import read_split
        from gnac.train import all_data_split, split_suffix
        root = resolve_data_root(None)
        split = all_data_split(root)
        self.assertEqual(split["tests"], {})
        self.assertEqual(split["train"], all_ids(root))
        for kind in ("iw", "ow"):
            s = read_split(kind)
            self.assertTrue(set(s["test"]) <= set(split["train"]), kind)
        self.assertEqual(split_suffix("all"), "")
        self.assertEqual(split_suffix("iw"), "-iw")
        self.assertEqual(split_suffix("ow"), "-ow")


class PackTest(unittest.TestCase):
    """`gnac.pack` -> `PackedRoot`: the same samples as the folder (images up to JPEG loss)."""

    def test_packed_samples_match_folder(self):
        from gnac.data import (PackedRoot, crop_ids, load_crops, load_raw, raw_ids, read_objects,
                               resolve_data_root)
        from gnac.pack import pack
        try:
            root = resolve_data_root(None)
        except FileNotFoundError:
            self.skipTest("no Cornell data")
        ids = set(crop_ids(root)[:2]) | set(raw_ids(root)[:1])
        with tempfile.TemporaryDirectory() as d:
            out = Path(d) / "few.npz"
            pack(root, out, ids=ids)
            packed = resolve_data_root(out)
            self.assertIsInstance(packed, PackedRoot)
            self.assertEqual(read_objects(packed), read_objects(root))
            for load in (load_crops, load_raw):
                a, b = load(root, ids), load(packed, ids)
                self.assertTrue(a)
                self.assertEqual([(s.image_id, s.name, s.kind) for s in a], [(s.image_id, s.name, s.kind) for s in b])
                for sa, sb in zip(a, b):
                    np.testing.assert_array_equal(sa.rects, sb.rects)
                    self.assertEqual(sa.image.shape, sb.image.shape)
                    diff = np.abs(sa.image.astype(np.int16) - sb.image.astype(np.int16)).mean()
                    self.assertLess(diff, 3.0, sa.name)


class TorchvisionResNetTest(unittest.TestCase):
    """Our ResNet backbone is torchvision's (v1.5 bottlenecks, `replace_stride_with_dilation`
    for the output stride): torchvision's weights, renamed, give the same features."""

    @staticmethod
    def renamed(tv_state: dict) -> dict:
        """torchvision resnet keys -> ours (`conv1`/`bn1` -> `stem.conv`/`stem.bn`,
        `layerL.B.convK`/`bnK` -> `layerL.B.convK.conv`/`.bn`, `downsample.0/1` -> `downsample.conv/bn`)."""
        out = {}
        for k, v in tv_state.items():
            if k.startswith("fc."):
                continue
            k = re.sub(r"^conv1\.", "stem.conv.", k)
            k = re.sub(r"^bn1\.", "stem.bn.", k)
            k = re.sub(r"\.conv(\d)\.", r".conv\1.conv.", k)
            k = re.sub(r"\.bn(\d)\.", r".conv\1.bn.", k)
            k = k.replace(".downsample.0.", ".downsample.conv.").replace(".downsample.1.", ".downsample.bn.")
            out[k] = v
        return out

    def check(self, output_stride: int, dilate: list[bool]) -> None:
        import torchvision
        from gnac.model import ResNetBackbone
        torch.manual_seed(5)
        tv = torchvision.models.resnet101(weights=None, replace_stride_with_dilation=dilate).eval()
        g = torch.Generator().manual_seed(6)
        for m in tv.modules():  # non-trivial batch norms, so a misplaced one shows
            if isinstance(m, torch.nn.BatchNorm2d):
                n = m.num_features
                m.weight.data = torch.rand(n, generator=g) * 0.5 + 0.5
                m.bias.data = torch.randn(n, generator=g) * 0.1
                m.running_mean = torch.randn(n, generator=g) * 0.1
                m.running_var = torch.rand(n, generator=g) + 0.5
        ours = ResNetBackbone((3, 4, 23, 3), output_stride).eval()
        ours.load_state_dict(self.renamed(tv.state_dict()), strict=True)
        x = torch.randn(1, 3, 96, 96, generator=g)
        with torch.no_grad():
            low, high = ours(x)
            t = tv.maxpool(tv.relu(tv.bn1(tv.conv1(x))))
            tv_low = tv.layer1(t)
            tv_high = tv.layer4(tv.layer3(tv.layer2(tv_low)))
        self.assertEqual(high.shape[-1], 96 // output_stride)
        torch.testing.assert_close(low, tv_low, rtol=0, atol=0)
        torch.testing.assert_close(high, tv_high, rtol=1e-5, atol=1e-5 * float(tv_high.abs().max()))

    def test_resnet101_output_stride_16_is_torchvision_with_layer4_dilated(self):
        self.check(16, [False, False, True])

    def test_resnet101_output_stride_8_is_torchvision_with_layers_3_and_4_dilated(self):
        self.check(8, [False, True, True])


class PinnedEvaluationTest(unittest.TestCase):
    """The shipped weights' exact k/n on a fixed crop subset (`tests/eval_pinned.json`): a scorer,
    decoder or data-reading change that moves one crop's verdict fails here (and the Rust
    evaluator is pinned to the same counts in tests/eval.rs)."""

    def test_shipped_weights_score_the_pinned_counts(self):
        from gnac.data import resolve_data_root
        from gnac.evaluate import evaluate_model, test_samples
        from gnac.splits import read_split
        pinned = json.loads((REPO_ROOT / "tests" / "eval_pinned.json").read_text())
        model, meta = load_folded(REPO_ROOT / pinned["weights"])
        self.assertEqual(meta["trigrasp.model_id"], pinned["model_id"],
                         "the shipped weights changed: redo tests/eval_pinned.json (its 'about' says how)")
        samples = test_samples(resolve_data_root(None), read_split(pinned["split"]))[: pinned["limit"]]
        acc = evaluate_model(model, samples, model.cfg)
        for metric in ("triangle", "triangle_strict", "rectangle"):
            self.assertEqual([getattr(acc, metric), acc.n], pinned[metric], metric)


if __name__ == "__main__":
    unittest.main()
