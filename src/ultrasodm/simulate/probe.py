"""Geometry of the curvilinear probe's image: fan of beams, pixel <-> (radius, angle), beam grid.

Image millimetres follow the TUS-REC convention: pixel (x, y) (1-based, x = column) sits at
``S @ (x, y, 0, 1)``; row y = 1 is the transducer face. The beams fan out from a virtual apex
``PROBE_RADIUS_MM`` above the centre of the face; a sample at radius r (from the apex) and angle
theta (from the image's vertical, positive towards +x) sits at
``(x_c + r sin theta, y_apex + r cos theta, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ultrasodm.simulate.config import PROBE_DEPTH_MM, PROBE_HALF_ANGLE_RAD, PROBE_RADIUS_MM


@dataclass(frozen=True)
class FanGeometry:
    image_size: tuple[int, int]  # (H, W)
    S: tuple[float, float]  # mm per pixel (x, y)
    face_centre: np.ndarray  # (3,) image mm of the middle of the transducer face
    apex: np.ndarray  # (3,) virtual apex of the beams, image mm
    pix_xy: np.ndarray  # (H, W, 2) image mm of every pixel
    pix_r: np.ndarray  # (H, W) radius from the apex, mm
    pix_theta: np.ndarray  # (H, W) beam angle, rad
    mask: np.ndarray  # (H, W) bool, inside the fan
    beam_theta: np.ndarray  # (n_beams,) beam angles of the coarse beam grid
    beam_r: np.ndarray  # (n_samples,) radii of the coarse beam grid (first = the face)

    @property
    def half_angle(self) -> float:
        return PROBE_HALF_ANGLE_RAD

    @property
    def r_min(self) -> float:
        return PROBE_RADIUS_MM

    @property
    def r_max(self) -> float:
        return PROBE_RADIUS_MM + PROBE_DEPTH_MM

    @property
    def pixel_mm(self) -> float:
        """The coarser pixel pitch (sets the anti-alias blur of the phantom's thin structures)."""
        return max(self.S)

    def polar_to_image(self, r: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """Image-mm (..., 2) of samples at radius r, angle theta."""
        return np.stack([self.apex[0] + r * np.sin(theta), self.apex[1] + r * np.cos(theta)], axis=-1)


def fan_geometry(image_size, S) -> FanGeometry:
    """Fan geometry for frames of ``image_size`` (H, W) and pixel scaling ``S`` (4x4 or (sx, sy))."""
    S = np.asarray(S, dtype=np.float64)
    sx, sy = (float(S[0, 0]), float(S[1, 1])) if S.ndim == 2 else (float(S[0]), float(S[1]))
    return _fan_geometry(int(image_size[0]), int(image_size[1]), round(sx, 12), round(sy, 12))


@lru_cache(maxsize=16)
def _fan_geometry(H: int, W: int, sx: float, sy: float) -> FanGeometry:
    xs = np.arange(1, W + 1) * sx
    ys = np.arange(1, H + 1) * sy
    X, Y = np.meshgrid(xs, ys)  # (H, W)
    face = np.array([sx * (W + 1) / 2.0, sy * 1.0, 0.0])
    apex = face - np.array([0.0, PROBE_RADIUS_MM, 0.0])
    dx, dy = X - apex[0], Y - apex[1]
    r = np.hypot(dx, dy)
    theta = np.arctan2(dx, dy)
    mask = (r >= PROBE_RADIUS_MM) & (r <= PROBE_RADIUS_MM + PROBE_DEPTH_MM) & (np.abs(theta) <= PROBE_HALF_ANGLE_RAD)
    # Coarse beam grid for the attenuation integral: one beam per two pixel columns (at least 48,
    # < 1.5 deg apart, so shadow edges move with the probe), a sample per pixel row in depth
    # (0.3-0.9 mm): shadows only need to be smooth, and the integral costs less than the pixels.
    n_beams = int(np.clip(W // 2, 48, 160))
    dr = float(np.clip(sy, 0.3, 0.9))
    n_samples = int(np.ceil(PROBE_DEPTH_MM / dr)) + 1
    beam_theta = np.linspace(-PROBE_HALF_ANGLE_RAD, PROBE_HALF_ANGLE_RAD, n_beams)
    beam_r = np.linspace(PROBE_RADIUS_MM, PROBE_RADIUS_MM + PROBE_DEPTH_MM, n_samples)
    return FanGeometry(
        image_size=(H, W),
        S=(sx, sy),
        face_centre=face,
        apex=apex,
        pix_xy=np.stack([X, Y], axis=-1),
        pix_r=r,
        pix_theta=theta,
        mask=mask,
        beam_theta=beam_theta,
        beam_r=beam_r,
    )
