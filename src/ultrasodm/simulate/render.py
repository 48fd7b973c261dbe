"""Render B-mode frames of a phantom at given probe poses.

``render(phantom, poses, image_size, S)`` -> uint8 [K, H, W]. ``poses`` are image-mm -> world
matrices [K, 4, 4] (the tracker pose times the calibration, ``tforms[i] @ C``); [K, M, 4, 4] averages
M sub-frame poses per frame in the envelope domain (motion blur during one frame's acquisition).

Per frame (all planes of a chunk in the batch dimension):
1. contact: the curved transducer face is pressed into the skin or stands above it; tissue within
   ``CONTACT_DECAY_MM`` of the face is displaced along the beams so the skin follows the face
   (soft-tissue compression), as in real images where the skin line runs along the whole face;
2. tissue at every pixel in the fan (``ArmModel.tissue``): diffuse and specular amplitude, label;
3. speckle: the oriented speckle volume (``speckle.py``) sampled at the same points;
4. attenuation: integrated along each beam of a coarse polar grid (bone -> acoustic shadow, blood ->
   slight enhancement, contact loss -> dark wedge), time-gain compensation of ``TGC_FRACTION`` of
   the soft-tissue loss, bilinearly interpolated to the pixels;
5. envelope = (diffuse * transmission + noise floor) * speckle + specular * transmission * (partly
   speckled), log-compressed over ``dynamic_range_db`` to uint8; display gain; black outside the fan.

Everything is element-wise (no reductions whose order depends on the thread count), so the same
inputs give the same bytes with any number of threads or any chunk size.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ultrasodm.simulate.phantom import ALPHA_TISSUE, Phantom
from ultrasodm.simulate.probe import FanGeometry, fan_geometry
from ultrasodm.simulate.speckle import build_speckle_volumes

CONTACT_DECAY_MM = 20.0  # depth over which the contact displacement fades out
CONTACT_CLAMP_MM = (-4.0, 8.0)  # at most 4 mm of gel gap / 8 mm of indentation are corrected
TGC_FRACTION = 0.75  # share of the soft-tissue attenuation the time-gain curve gives back
WHITE_LEVEL = 16.0  # envelope shown as 255
NOISE_FLOOR_DB = -56.0  # electronic noise relative to WHITE_LEVEL (visible in shadows)
CONTACT_LOSS_TRANSMISSION = 0.04  # what gets through a beam that lost acoustic contact
CONTACT_LOSS_EDGE_RAD = float(np.deg2rad(2.0))


@dataclass
class FrameEffects:
    """Per-frame acquisition effects (events.py builds them). Arrays of length K or None."""

    gain: np.ndarray | None = None  # display gain, 1 = none
    wedge_side: np.ndarray | None = None  # poor contact: 0 none, -1 left (x < centre), +1 right
    wedge_frac: np.ndarray | None = None  # share of the fan's opening angle that lost contact


@dataclass
class RenderMaps:
    """Extra per-pixel outputs of the first sub-pose of each frame (for landmarks and tests)."""

    label: np.ndarray  # int8 [K, H, W] (phantom.LABELS; 0 outside the fan)
    transmission: np.ndarray  # float32 [K, H, W] two-way transmission incl. TGC, 0 outside the fan


class _PixelIndex:
    """Fixed interpolation weights of the in-fan pixels on the beam grid (depends on geometry only)."""

    def __init__(self, geo: FanGeometry):
        self.flat = np.flatnonzero(geo.mask.ravel())
        r = geo.pix_r.ravel()[self.flat]
        th = geo.pix_theta.ravel()[self.flat]
        nb, nr = len(geo.beam_theta), len(geo.beam_r)
        tb = np.clip((th - geo.beam_theta[0]) / (geo.beam_theta[1] - geo.beam_theta[0]), 0, nb - 1 - 1e-6)
        tr = np.clip((r - geo.beam_r[0]) / (geo.beam_r[1] - geo.beam_r[0]), 0, nr - 1 - 1e-6)
        self.ib, self.ir = np.floor(tb).astype(np.int64), np.floor(tr).astype(np.int64)
        self.fb = torch.from_numpy((tb - self.ib).astype(np.float32))
        self.fr = torch.from_numpy((tr - self.ir).astype(np.float32))
        self.nr = nr
        self.x = torch.from_numpy(geo.pix_xy[..., 0].ravel()[self.flat].astype(np.float32))
        self.y = torch.from_numpy(geo.pix_xy[..., 1].ravel()[self.flat].astype(np.float32))
        self.sin = torch.from_numpy(np.sin(th).astype(np.float32))
        self.cos = torch.from_numpy(np.cos(th).astype(np.float32))
        self.decay = torch.from_numpy(_decay(r - geo.r_min).astype(np.float32))
        self.theta = th


def _decay(depth_mm: np.ndarray) -> np.ndarray:
    return np.clip(1.0 - depth_mm / CONTACT_DECAY_MM, 0.0, 1.0) ** 2


def _bilinear(grid: torch.Tensor, idx: _PixelIndex) -> torch.Tensor:
    """(k, nb, nr) beam-grid values -> (k, P) at the in-fan pixels."""
    flat = grid.reshape(grid.shape[0], -1)
    i00 = torch.from_numpy(idx.ib * idx.nr + idx.ir)
    v00, v01 = flat[:, i00], flat[:, i00 + 1]
    v10, v11 = flat[:, i00 + idx.nr], flat[:, i00 + idx.nr + 1]
    top = v00 + (v01 - v00) * idx.fr
    bottom = v10 + (v11 - v10) * idx.fr
    return top + (bottom - top) * idx.fb


def _apply(T: torch.Tensor, x: torch.Tensor, y: torch.Tensor):
    """Image-mm points (z = 0) -> Q frame, element-wise (no BLAS: bit-identical for any thread count).
    T (k, 4, 4); x, y broadcastable to (k, P)."""

    def row(i):
        return T[:, i, 0, None] * x + T[:, i, 1, None] * y + T[:, i, 3, None]

    return row(0), row(1), row(2)


def _is_parallel(q_from_image: np.ndarray) -> np.ndarray:
    """True where the image's lateral axis runs along the arms (Q y): 'par' speckle orientation."""
    ex = q_from_image[..., :3, 0]
    return np.abs(ex[..., 1]) >= np.abs(ex[..., 0])


def _envelope(
    phantom: Phantom, T: torch.Tensor, par: np.ndarray, geo: FanGeometry, idx: _PixelIndex, vols, wedge_side, wedge_frac
):
    """Envelope (k, P) at the in-fan pixels for image->Q transforms T (k, 4, 4)."""
    arm = phantom.arm
    k = T.shape[0]
    th_b = torch.from_numpy(geo.beam_theta.astype(np.float32))
    r_b = torch.from_numpy(geo.beam_r.astype(np.float32))
    apex_x, apex_y = float(geo.apex[0]), float(geo.apex[1])

    # 1. contact: how deep the face of each beam sits below the skin (k, nb)
    fx = apex_x + geo.r_min * torch.sin(th_b)
    fy = apex_y + geo.r_min * torch.cos(th_b)
    qx, qy, qz = _apply(T, fx[None], fy[None])
    face_depth = arm.skin_depth(*phantom.q_to_arm(qx, qy, qz)).clamp(*CONTACT_CLAMP_MM)  # (k, nb)

    # 2.-3. tissue and speckle at the pixels, displaced by the contact compression
    fd = face_depth
    ib = torch.from_numpy(idx.ib)
    fb = idx.fb
    d_pix = (fd[:, ib] + (fd[:, torch.clamp(ib + 1, max=fd.shape[1] - 1)] - fd[:, ib]) * fb) * idx.decay  # (k, P)
    x = idx.x - d_pix * idx.sin
    y = idx.y - d_pix * idx.cos
    qx, qy, qz = _apply(T, x, y)
    # beam direction (sin theta, cos theta, 0) of each pixel, in arm coordinates
    bqx = T[:, 0, 0, None] * idx.sin + T[:, 0, 1, None] * idx.cos
    bqy = T[:, 1, 0, None] * idx.sin + T[:, 1, 1, None] * idx.cos
    bqz = T[:, 2, 0, None] * idx.sin + T[:, 2, 1, None] * idx.cos
    beam = (torch.where(qx >= 0, bqx, -bqx), bqz, bqy)  # mirrored like the points (Phantom.q_to_arm)
    tissue = arm.tissue(*phantom.q_to_arm(qx, qy, qz), blur_mm=0.5 * geo.pixel_mm, beam=beam)
    off = [float(v) for v in phantom.speckle_offset]
    speckle = torch.empty_like(qx)
    for name, sel in (("par", par), ("per", ~par)):
        if sel.any():
            rows = torch.from_numpy(np.flatnonzero(sel))
            speckle[rows] = vols[name].sample(qx[rows] + off[0], qy[rows] + off[1], qz[rows] + off[2])

    # 4. attenuation along the beams (k, nb, nr), exclusive running sum: a sample is not shadowed
    # by itself, so the top of the bone cortex stays bright.
    decay_b = torch.from_numpy(_decay(geo.beam_r - geo.r_min).astype(np.float32))
    d_b = face_depth[:, :, None] * decay_b[None, None, :]
    bx = apex_x + r_b[None, None, :] * torch.sin(th_b)[None, :, None] - d_b * torch.sin(th_b)[None, :, None]
    by = apex_y + r_b[None, None, :] * torch.cos(th_b)[None, :, None] - d_b * torch.cos(th_b)[None, :, None]
    qx_b, qy_b, qz_b = _apply(T, bx.reshape(k, -1), by.reshape(k, -1))
    alpha = arm.alpha(*phantom.q_to_arm(qx_b, qy_b, qz_b)).view(k, len(th_b), len(r_b))
    dr = float(geo.beam_r[1] - geo.beam_r[0])
    loss = torch.cumsum(alpha * dr, dim=-1) - alpha * dr
    tgc = TGC_FRACTION * ALPHA_TISSUE * (r_b - geo.r_min)
    transmission = torch.exp(tgc[None, None, :] - loss)
    if wedge_side is not None and np.any(wedge_side != 0):
        transmission = transmission * _contact_loss(geo.beam_theta, wedge_side, wedge_frac)[:, :, None]
    trans_pix = _bilinear(transmission, idx)

    # 5. envelope
    floor = WHITE_LEVEL * 10 ** (NOISE_FLOOR_DB / 20)
    env = (tissue.diffuse * trans_pix + floor) * speckle + tissue.specular * trans_pix * (0.5 + 0.5 * speckle)
    return env, tissue.label, trans_pix


def _contact_loss(beam_theta: np.ndarray, side: np.ndarray, frac: np.ndarray) -> torch.Tensor:
    """(k, nb) transmission factor of a lateral wedge of beams that lost acoustic contact."""
    half = float(beam_theta[-1])
    side = np.asarray(side, dtype=np.float64)[:, None]
    frac = np.asarray(frac, dtype=np.float64)[:, None]
    # distance (rad) into the lost wedge, counted from its inner edge; > 0 inside
    edge = half - 2 * half * frac
    into = side * beam_theta[None, :] - edge
    t = np.clip(into / CONTACT_LOSS_EDGE_RAD + 0.5, 0.0, 1.0)
    w = t * t * (3.0 - 2.0 * t)  # smoothstep over the edge: exactly 1 (no loss) a degree outside
    factor = 1.0 - (1.0 - CONTACT_LOSS_TRANSMISSION) * w
    factor = np.where(side == 0, 1.0, factor)
    return torch.from_numpy(factor.astype(np.float32))


def render(
    phantom: Phantom,
    poses,
    image_size,
    S,
    effects: FrameEffects | None = None,
    return_maps: bool = False,
    chunk: int = 16,
):
    """Frames (uint8 [K, H, W]) seen at ``poses`` (image mm -> world, [K, 4, 4] or [K, M, 4, 4]).

    ``image_size`` = (H, W); ``S`` the 4x4 pixel -> mm scaling of the frames (``config.scaled_S``).
    With ``return_maps`` also returns ``RenderMaps`` (labels, transmission) of the first sub-pose.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim == 3:
        poses = poses[:, None]
    if poses.ndim != 4 or poses.shape[-2:] != (4, 4):
        raise ValueError(f"poses must be [K,4,4] or [K,M,4,4], got {poses.shape}")
    K, M = poses.shape[:2]
    H, W = int(image_size[0]), int(image_size[1])
    geo = fan_geometry((H, W), S)
    idx = _PixelIndex(geo)
    vols = build_speckle_volumes(phantom.speckle_seed, phantom.psf_fwhm_mm, geo.S)
    q_from_image = phantom.q_from_world[None, None] @ poses  # (K, M, 4, 4)
    par = _is_parallel(q_from_image[:, 0])
    effects = effects or FrameEffects()
    wedge_side = effects.wedge_side if effects.wedge_side is not None else np.zeros(K, dtype=np.int64)
    wedge_frac = effects.wedge_frac if effects.wedge_frac is not None else np.zeros(K)
    gain = effects.gain if effects.gain is not None else np.ones(K)

    frames = np.zeros((K, H * W), dtype=np.uint8)
    labels = np.zeros((K, H * W), dtype=np.int8) if return_maps else None
    trans = np.zeros((K, H * W), dtype=np.float32) if return_maps else None
    dr_db = float(phantom.dynamic_range_db)
    with torch.no_grad():
        for s in range(0, K, chunk):
            sl = slice(s, min(K, s + chunk))
            env = None
            for m in range(M):  # sub-frame poses, summed in a fixed order
                T = torch.from_numpy(q_from_image[sl, m].astype(np.float32))
                e, lab, tr = _envelope(phantom, T, par[sl], geo, idx, vols, wedge_side[sl], wedge_frac[sl])
                env = e if env is None else env + e
                if m == 0 and return_maps:
                    labels[sl][:, idx.flat] = lab.numpy()
                    trans[sl][:, idx.flat] = tr.numpy()
            env = env / M
            db = 20.0 * torch.log10(env / WHITE_LEVEL)
            gray = torch.clamp((db + dr_db) / dr_db, 0.0, 1.0) * 255.0
            gray = gray * torch.from_numpy(np.asarray(gain[sl], dtype=np.float32))[:, None]
            gray = torch.clamp(torch.round(gray), 0, 255).to(torch.uint8)
            frames[sl][:, idx.flat] = gray.numpy()
    frames = frames.reshape(K, H, W)
    if return_maps:
        return frames, RenderMaps(labels.reshape(K, H, W), trans.reshape(K, H, W))
    return frames
