"""Torch datasets: samples -> (normalised input, confidence, angle, width targets)."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from .augment import AugmentParams, Similarity, jitter_colour, random_similarity
from .config import GnacConfig
from .data import Sample
from .targets import grasp_maps


def normalize(img: torch.Tensor, cfg: GnacConfig) -> torch.Tensor:
    """[3, H, W] (or [N, 3, H, W]) RGB in 0..255 -> (rgb/255 - mean) / std, as the network expects."""
    mean = torch.tensor(cfg.mean, dtype=torch.float32).view(3, 1, 1)
    std = torch.tensor(cfg.std, dtype=torch.float32).view(3, 1, 1)
    return (img.float() / 255.0 - mean) / std


def image_tensor(image: np.ndarray) -> torch.Tensor:
    """H x W x 3 uint8 -> float [3, H, W] in 0..255."""
    return torch.from_numpy(image).permute(2, 0, 1).float()


def network_view(sample: Sample, cfg: GnacConfig) -> tuple[torch.Tensor, np.ndarray]:
    """The un-augmented network input of a sample ([3, S, S], 0..255) and its rectangles in
    network-input pixels: a crop of the input size as it is, anything else warped to it."""
    size = cfg.input_size
    if sample.kind == "crop" and sample.image.shape[:2] == (size, size):
        return image_tensor(sample.image), sample.rects.copy()
    tf = Similarity.make(sample.crop_centre, size, scale=sample.base_scale(size))
    return tf.warp(sample.image, size), tf.rects(sample.rects)


class GraspDataset(Dataset):
    """Training samples with random augmentation (or none: `augment=None`, then every sample is
    warped to the input size by its base transform only). `repeat_raw` lists each raw frame that
    many times per epoch (each visit is a fresh random crop of the frame)."""

    def __init__(self, samples: list[Sample], cfg: GnacConfig, augment: AugmentParams | None,
                 repeat_raw: int = 1, seed: int = 0) -> None:
        self.items = [s for s in samples for _ in range(repeat_raw if s.kind == "raw" else 1)]
        self.cfg, self.augment, self.seed = cfg, augment, seed
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.items)

    def set_epoch(self, epoch: int) -> None:
        """Different (but reproducible) augmentations every epoch."""
        self.epoch = epoch

    def __getitem__(self, i: int):
        s, size = self.items[i], self.cfg.input_size
        if self.augment is None:
            img, rects = network_view(s, self.cfg)
        else:
            rng = np.random.default_rng([self.seed, self.epoch, i])
            tf = random_similarity(s.crop_centre, s.base_scale(size), s.kind == "raw", size,
                                   self.augment, rng)
            img = jitter_colour(tf.warp(s.image, size), self.augment, rng)
            rects = tf.rects(s.rects)
        conf, angle, width = grasp_maps(rects, size, self.cfg.angle_bins, self.cfg.width_scale)
        return (normalize(img, self.cfg), torch.from_numpy(conf), torch.from_numpy(angle),
                torch.from_numpy(width)[None])
