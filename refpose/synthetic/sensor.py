"""Image formation: from linear radiance to an 8-bit photograph, by day and by night.

Night follows what makes real night photos hard to match against day photos: very little light,
an auto-exposure gain applied to linear light, shot and read noise amplified by that gain, a colour
cast from sodium/LED lamps, gamma, and on some images blur from long exposures.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class DaySensor:
    target_median: float = 0.20  # auto exposure: median linear value of the image
    noise: float = 0.004  # Gaussian noise on the gamma-encoded image


@dataclass(frozen=True)
class NightSensor:
    target_mean: float = 0.06  # auto exposure: mean linear value after gain ...
    gain_range: tuple = (3.0, 14.0)  # ... with the gain on linear light limited to this range
    shot: float = 0.006  # shot-noise variance per unit of (gained) signal
    read: float = 0.015  # read noise sigma after gain (linear light)
    cast: tuple = (1.06, 0.95, 0.78)
    blur_p: float = 0.35  # fraction of images with blur
    blur_sigma: tuple = (0.8, 1.8)


def day_image(radiance: np.ndarray, rng: np.random.Generator, s: DaySensor = DaySensor()) -> np.ndarray:
    med = float(np.median(radiance))
    scale = np.clip(s.target_median / max(med, 1e-4), 0.6, 1.8)
    x = np.clip(radiance * scale, 0, 1) ** (1 / 2.2)
    x = x + rng.normal(0, s.noise, x.shape).astype(np.float32)
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)


def night_image(radiance: np.ndarray, rng: np.random.Generator, s: NightSensor = NightSensor()) -> np.ndarray:
    gain = np.clip(s.target_mean / max(float(radiance.mean()), 1e-6), *s.gain_range) * rng.uniform(0.85, 1.15)
    x = radiance * gain
    x = x + rng.normal(0, 1, x.shape).astype(np.float32) * np.sqrt(np.clip(x, 0, None) * s.shot)
    read = rng.normal(0, s.read, x.shape).astype(np.float32)
    read = cv2.GaussianBlur(read, (0, 0), 0.6) * 1.6  # demosaicing correlates neighbouring pixels
    x = x + read
    cast = np.asarray(s.cast, np.float32) * rng.uniform(0.93, 1.07, 3).astype(np.float32)
    x = np.clip(x * cast, 0, 1) ** (1 / 2.2)
    if rng.random() < s.blur_p:
        if rng.random() < 0.5:
            x = cv2.GaussianBlur(x, (0, 0), rng.uniform(*s.blur_sigma))
        else:  # camera shake: a short line kernel
            k = int(rng.integers(5, 10))
            ker = np.zeros((k, k), np.float32)
            a = rng.uniform(0, np.pi)
            c = (k - 1) / 2
            cv2.line(
                ker,
                (int(round(c - c * np.cos(a))), int(round(c - c * np.sin(a)))),
                (int(round(c + c * np.cos(a))), int(round(c + c * np.sin(a)))),
                1.0,
                1,
            )
            x = cv2.filter2D(x, -1, ker / ker.sum())
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)
