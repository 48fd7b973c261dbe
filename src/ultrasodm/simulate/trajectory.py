"""Probe trajectories of the TUS-REC2024 protocols, on the skin of the phantom's forearm.

A protocol is ``{LH,RH}_{Par,Per}_{L,C,S}_{DtP,PtD}``: arm; image plane parallel to the sweep
(mostly in-plane motion) or perpendicular to it (mostly elevational motion); straight line, one
arc (C) or an S-curve across the skin, seen from above; distal-to-proximal (wrist -> elbow) or the
reverse.

A sweep: the probe's contact point moves along the path on the skin at 0.4-0.6 mm per frame (slowly
varying), with short reversals of direction; the probe faces into the arm (image y = inward skin
normal) and turns with the path. On top, about the centre of the transducer face (all in
``SimConfig``, with the sources of the ranges):

- the drag tilt: the probe leans into the direction it is pushed (handle ahead, face behind) by a
  few degrees that follow the signed sweep velocity with the hand's lag and flip at reversals;
- the habitual tilt: a per-sweep tilt towards the elbow that does not flip with the direction, so
  the speckle drifts axially with the sign of travel (the Per sweeps' direction cue);
- a slow wobble of the hand (band-limited noise below 1 Hz, about a degree and half a millimetre);
- physiological tremor (8-12 Hz, ~50 um RMS), synthesised at 5x the frame rate and sampled at it,
  so the part above the 10 Hz Nyquist rate aliases into the frames as it does in a real acquisition.

Events (events.py) change the motion: rapid bursts (x3-5 speed, blurred frames) and lateral slips.
With ``lean_deg: [0, 0]``, ``wobble_*: 0`` and the 1-4 Hz, 1.5 deg / 0.3 mm tremor of
``config/ablations/hard_synthetic.yaml`` the sweeps are exactly those of the earlier simulator
(the extra random draws are only made when a term is switched on).

The probe keeps a fixed hand orientation: for Par the image's +x points towards the elbow, for Per
the image's +z (elevation) does; mirrored anatomy of the left arm then mirrors the images.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ultrasodm.simulate.config import FRAME_RATE_HZ, SimConfig
from ultrasodm.simulate.events import event_labels, frame_effects, schedule
from ultrasodm.simulate.phantom import ArmModel, Phantom, arm_to_q_matrix
from ultrasodm.simulate.render import FrameEffects

ARMS = ("LH", "RH")
PLANES = ("Par", "Per")
PATHS = ("L", "C", "S")
DIRECTIONS = ("DtP", "PtD")
PRESS_MM = 0.5  # the face centre sits this far into the skin
BLUR_SUBFRAMES = 5


@dataclass(frozen=True)
class Protocol:
    arm: str
    plane: str
    path: str
    direction: str

    @property
    def name(self) -> str:
        return f"{self.arm}_{self.plane}_{self.path}_{self.direction}"

    @classmethod
    def parse(cls, name: str) -> "Protocol":
        parts = name.split("_")
        if (
            len(parts) != 4
            or parts[0] not in ARMS
            or parts[1] not in PLANES
            or parts[2] not in PATHS
            or parts[3] not in DIRECTIONS
        ):
            raise ValueError(f"not a TUS-REC2024 protocol name: {name!r}")
        return cls(*parts)


def _balanced_order() -> list[Protocol]:
    """The 24 protocols in an order where every aligned block of 4 holds both arms, planes and
    directions (a half fraction of the 2^3 design) and, within each block, all three paths."""
    combos = [
        ("LH", "Par", "DtP"),
        ("LH", "Per", "PtD"),
        ("RH", "Par", "PtD"),
        ("RH", "Per", "DtP"),
        ("LH", "Par", "PtD"),
        ("LH", "Per", "DtP"),
        ("RH", "Par", "DtP"),
        ("RH", "Per", "PtD"),
    ]
    out = []
    for i in range(24):
        arm, plane, direction = combos[i % 8]
        path = PATHS[(i + 2 * (i // 8)) % 3]  # i, i+8, i+16 get three different paths
        out.append(Protocol(arm, plane, path, direction))
    assert len({p.name for p in out}) == 24
    return out


PROTOCOL_ORDER = tuple(_balanced_order())  # also the index of each scan's random stream (dataset._scan_rng)


def _paired_order() -> list[Protocol]:
    """The 24 protocols in blocks of 4 that each hold ONE arm with both planes in both directions
    (arms alternate between blocks); within a block three paths, and over the three blocks of an arm
    every (plane, direction) gets all three paths."""
    combos = [("Par", "DtP"), ("Per", "PtD"), ("Par", "PtD"), ("Per", "DtP")]
    out = []
    for block in range(6):
        arm = ARMS[block % 2]
        for j, (plane, direction) in enumerate(combos):
            out.append(Protocol(arm, plane, PATHS[(j + block // 2) % 3], direction))
    assert len({p.name for p in out}) == 24
    return out


PAIRED_ORDER = tuple(_paired_order())
# How the protocols are dealt to subjects (config simulate.protocol_design):
# - paired: a subject's scans are one arm, swept along each plane in BOTH directions, so that within
#   every subject the direction of travel is the only thing that tells a DtP scan from its PtD
#   partner (with four real-looking protocols per subject, the way to keep direction unconfounded);
# - half_fraction (the earlier simulator): each block of 4 is a half fraction of arm x plane x
#   direction, so within a subject the arm decides the direction of each plane (LH Per is PtD
#   whenever RH Per is DtP), and a network can read the direction off the mirrored anatomy.
PROTOCOL_DESIGNS = {"paired": PAIRED_ORDER, "half_fraction": PROTOCOL_ORDER}


def protocols_for_subject(subject_index: int, scans_per_subject: int, design: str = "paired") -> list[Protocol]:
    """Which protocols subject ``subject_index`` gets: consecutive blocks of the design's order
    (``PROTOCOL_DESIGNS``), so that every protocol is used once 24 scans have been handed out
    (e.g. 6 subjects x 4)."""
    if design not in PROTOCOL_DESIGNS:
        raise ValueError(f"simulate.protocol_design: {design!r} is not one of {sorted(PROTOCOL_DESIGNS)}")
    order = PROTOCOL_DESIGNS[design]
    n = int(scans_per_subject)
    picks = [order[(n * subject_index + j) % 24] for j in range(n)]
    return sorted(picks, key=lambda p: p.name)


# --------------------------------------------------------------------------- smooth noise
OVERSAMPLE = 5  # band-limited noise above the Nyquist rate is synthesised at 5x the frame rate


def band_noise(rng: np.random.Generator, n: int, dims: int, band_hz, fs: float = FRAME_RATE_HZ) -> np.ndarray:
    """(n, dims) noise band-limited to ``band_hz`` (FFT mask), scaled to std 0.5 (peaks about +-1).

    A band reaching above fs / 2 (tremor at 8-12 Hz against 20 frames/s) is synthesised at
    ``OVERSAMPLE`` x fs and then sampled at fs: the frames see its aliases, as a real probe does
    (an FFT mask at fs would silently drop everything above 10 Hz)."""
    if band_hz[1] > fs / 2:
        fine = band_noise(rng, n * OVERSAMPLE, dims, band_hz, fs * OVERSAMPLE)[::OVERSAMPLE]
        std = fine.std(axis=0, keepdims=True)
        return 0.5 * fine / np.where(std > 0, std, 1.0)
    m = max(n, 32)  # enough frequency bins for short sequences
    white = rng.standard_normal((m, dims))
    spec = np.fft.rfft(white, axis=0)
    f = np.fft.rfftfreq(m, d=1.0 / fs)
    spec[(f < band_hz[0]) | (f > band_hz[1])] = 0.0
    out = np.fft.irfft(spec, n=m, axis=0)[:n]
    std = out.std(axis=0, keepdims=True)
    return 0.5 * out / np.where(std > 0, std, 1.0)


# --------------------------------------------------------------------------- probe on the skin
def probe_poses(
    arm: ArmModel, side: int, plane: str, u, w, heading, face_centre, press: float = PRESS_MM
) -> np.ndarray:
    """Image-mm -> Q poses (N, 4, 4) of a probe touching the skin at arm coordinates (u, w).

    ``heading`` (N, 2): path direction in (u, w) (the sweep's tangent, pointing to +w); the probe
    faces into the arm along the inward skin normal.
    """
    u = torch.as_tensor(np.asarray(u, dtype=np.float64))
    w = torch.as_tensor(np.asarray(w, dtype=np.float64))
    eps = 1e-3
    f = arm.skin_top(u, w)
    f_u = (arm.skin_top(u + eps, w) - arm.skin_top(u - eps, w)) / (2 * eps)
    f_w = (arm.skin_top(u, w + eps) - arm.skin_top(u, w - eps)) / (2 * eps)
    f, f_u, f_w = f.numpy(), f_u.numpy(), f_w.numpy()
    u, w = u.numpy(), w.numpy()
    normal = np.stack([-f_u, np.ones_like(f), -f_w], axis=1)  # outward normal of v = f(u, w)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    heading = np.asarray(heading, dtype=np.float64)
    tangent = np.stack([heading[:, 0], f_u * heading[:, 0] + f_w * heading[:, 1], heading[:, 1]], axis=1)
    tangent -= np.sum(tangent * normal, axis=1, keepdims=True) * normal
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    contact = np.stack([u, f, w], axis=1) - press * normal

    M = arm_to_q_matrix(side)
    contact_q = contact @ M[:3, :3].T + M[:3, 3]
    n_q, t_q = normal @ M[:3, :3].T, tangent @ M[:3, :3].T  # t_q points to +Q y (towards the elbow)
    e_y = -n_q
    if plane == "Par":
        e_x = t_q
        e_z = np.cross(e_x, e_y)
    else:
        e_z = t_q
        e_x = np.cross(e_y, e_z)
    R = np.stack([e_x, e_y, e_z], axis=2)  # columns
    poses = np.tile(np.eye(4), (len(u), 1, 1))
    poses[:, :3, :3] = R
    poses[:, :3, 3] = contact_q - R @ np.asarray(face_centre, dtype=np.float64)
    return poses


def _about_point(rotvec: np.ndarray, shift: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(N, 4, 4) rigid motions in image mm: rotation ``rotvec`` about ``point``, then ``shift``."""
    R = Rotation.from_rotvec(rotvec).as_matrix()
    out = np.tile(np.eye(4), (len(R), 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = point - R @ point + shift
    return out


def _partial(T: np.ndarray, fraction: float) -> np.ndarray:
    """The rigid motion T (4, 4) scaled to ``fraction`` of its rotation angle and translation."""
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(fraction * Rotation.from_matrix(T[:3, :3]).as_rotvec()).as_matrix()
    out[:3, 3] = fraction * T[:3, 3]
    return out


# --------------------------------------------------------------------------- drag tilt
def lean_angle(
    velocity_w: np.ndarray, base_speed: float, lean_deg: float, lag_s: float, fs: float = FRAME_RATE_HZ
) -> np.ndarray:
    """(N,) signed lean (deg) of the probe towards +w (the elbow) for the velocity ``velocity_w``
    (mm/frame along +w, per step i-1 -> i): ``lean_deg`` at the nominal speed, saturating at it for
    faster motion (a rapid burst does not tip the probe over), through a first-order lag of
    ``lag_s`` (the hand turns the probe after it starts pushing: the lean flips over a few frames
    at a reversal, so it is seen in a window, not jumped to)."""
    target = lean_deg * np.clip(np.asarray(velocity_w, dtype=np.float64) / base_speed, -1.0, 1.0)
    a = float(np.exp(-1.0 / (max(lag_s, 1e-9) * fs)))
    out = np.empty_like(target)
    state = 0.0  # the probe starts upright, at rest
    for i, t in enumerate(target):
        state = a * state + (1.0 - a) * t
        out[i] = state
    return out


def drag_tilt(velocity_w: np.ndarray, base_speed: float, lean_deg: float, lag_s: float, plane: str) -> np.ndarray:
    """(N, 3) rotation vectors (image frame, rad) of the lean into the direction of travel, about
    the face centre. The image axis along +w is e_z (Per) or e_x (Par); tilting about
    k = e_w x e_y by the signed lean turns the depth axis e_y away from the travel direction, so the
    handle (at -e_y) leads: e_y' = cos(l) e_y - sin(l) e_w. Per: k = -e_x (an out-of-plane tilt);
    Par: k = +e_z (an in-plane rotation)."""
    lean = np.deg2rad(lean_angle(velocity_w, base_speed, lean_deg, lag_s))
    return lean[:, None] * tilt_axis(plane)[None, :]


def tilt_axis(plane: str) -> np.ndarray:
    """The image-frame axis about which a positive angle tilts the probe towards +w (the elbow):
    -e_x for Per (out of plane), +e_z for Par (in plane); see ``drag_tilt``."""
    return np.array([-1.0, 0.0, 0.0]) if plane == "Per" else np.array([0.0, 0.0, 1.0])


# --------------------------------------------------------------------------- a whole sweep
@dataclass
class Sweep:
    protocol: Protocol
    poses: np.ndarray  # (N, 4, 4) image mm -> world, the true pose of each frame
    sub_poses: dict  # frame -> (BLUR_SUBFRAMES, 4, 4) poses averaged into that (blurred) frame
    events: np.ndarray  # uint8 (N,) event codes
    effects: FrameEffects  # image-side effects (gain, contact loss)
    intervals: list  # the scheduled Interval list
    path_speed: np.ndarray  # (N,) signed speed of the contact point along the path, mm/frame (0 at frame 0)
    base_speed: float  # the sweep's nominal speed, mm/frame


def _path_shape(path: str, t: np.ndarray, length: float, amplitude: float) -> tuple[np.ndarray, np.ndarray]:
    """Lateral offset u(t) and du/dt of the path at w-progress t (mm)."""
    if path == "L":
        return np.zeros_like(t), np.zeros_like(t)
    cycles = 0.5 if path == "C" else 1.0
    k = 2 * np.pi * cycles / length
    return amplitude * np.sin(k * t), amplitude * k * np.cos(k * t)


def simulate_sweep(
    phantom: Phantom,
    protocol: Protocol,
    n_frames: int,
    cfg: SimConfig,
    rng: np.random.Generator,
    face_centre: np.ndarray,
) -> Sweep:
    """One scan's trajectory, events and per-frame effects (deterministic given ``rng``)."""
    arm = phantom.arm
    side = 1 if protocol.arm == "RH" else -1
    direction = 1.0 if protocol.direction == "DtP" else -1.0
    lo, hi = cfg.speed_mm_per_frame
    base = float(rng.uniform(lo, hi))
    intervals = schedule(rng, n_frames, cfg.events, cfg.reversals_per_100_frames)

    # speed of the contact point along the path, per step i-1 -> i (index i)
    speed = np.clip(base * (1.0 + 0.15 * band_noise(rng, n_frames, 1, (0.05, 0.5))[:, 0]), lo, hi)
    for iv in intervals:
        if iv.kind == "rapid_motion":
            speed[iv.start : iv.start + iv.length] *= iv.params["speed_factor"]
        elif iv.kind == "reversal":
            bump = np.sin(np.pi * (np.arange(iv.length) + 0.5) / iv.length) ** 2  # 0 -> 1 -> 0
            speed[iv.start : iv.start + iv.length] *= 1.0 - 2.0 * bump  # forward -> back -> forward
    speed[0] = 0.0
    s = np.cumsum(speed)  # arc length along the path, frame 0 at s = 0

    # path on the skin, parameterised by arc length (dense polyline, inverted by interpolation)
    length = n_frames * base
    # the path's shape is laid out over the nominal real sweep length (SimConfig.path_length_mm)
    path_length = max(float(cfg.path_length_mm), length) if cfg.path_length_mm > 0 else length
    amp_range = {"L": (0.0, 0.0), "C": (0.10, 0.15), "S": (0.06, 0.10)}[protocol.path]
    amplitude = float(np.clip(rng.uniform(*amp_range) * path_length, 0.0, 15.0)) * float(rng.choice([-1, 1]))
    w_start = -direction * length / 2 + rng.uniform(-15.0, 15.0)
    u0 = rng.uniform(-12.0, 12.0)
    # where along the nominal path this sweep's stretch starts (no draw without a nominal length:
    # the earlier sweeps stay exact)
    phase = float(rng.uniform(0.0, path_length - length)) if cfg.path_length_mm > 0 else 0.0
    t = np.arange(s.min() - 10.0, s.max() + 10.0, 0.05)
    du, dudt = _path_shape(protocol.path, t + phase, path_length, amplitude)
    u_phase = _path_shape(protocol.path, np.array([phase]), path_length, amplitude)[0][0]
    du = du - u_phase  # the stretch starts at u0, wherever along the path it lies (0 when phase = 0)
    pu, pw = u0 + du, w_start + direction * t
    pv = arm.skin_top(torch.from_numpy(pu), torch.from_numpy(pw)).numpy()
    seg = np.sqrt(np.diff(pu) ** 2 + np.diff(pv) ** 2 + np.diff(pw) ** 2)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    arc -= np.interp(0.0, t, arc)
    t_frames = np.interp(s, arc, t)
    u_path, dudt_f = _path_shape(protocol.path, t_frames + phase, path_length, amplitude)
    u = u0 + (u_path - u_phase)
    w = w_start + direction * t_frames
    heading = np.stack([dudt_f * direction, np.ones_like(dudt_f)], axis=1)  # (du, dw) with dw > 0
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)

    # lateral slips: a jump towards the image's -x (left) or +x (right), spread over the interval
    nominal = probe_poses(arm, side, protocol.plane, u, w, heading, face_centre)
    M = arm_to_q_matrix(side)[:3, :3]
    ex_arm = nominal[:, :3, 0] @ M  # image x in arm coordinates (M is its own inverse)
    ex_uw = ex_arm[:, [0, 2]] / np.linalg.norm(ex_arm[:, [0, 2]], axis=1, keepdims=True)
    offset = np.zeros((n_frames, 2))
    for iv in intervals:
        if iv.kind == "slip":
            jump = iv.params["side"] * iv.params["distance_mm"] * ex_uw[iv.start]
            ramp = np.clip((np.arange(n_frames) - iv.start + 1) / iv.length, 0.0, 1.0)
            offset += ramp[:, None] * jump[None, :]
    if np.any(offset != 0):
        nominal = probe_poses(arm, side, protocol.plane, u + offset[:, 0], w + offset[:, 1], heading, face_centre)

    # hand tremor in all six degrees of freedom, about the centre of the transducer face
    tremor = band_noise(rng, n_frames, 6, cfg.tremor_hz)
    rot = np.deg2rad(cfg.tremor_deg) * tremor[:, :3]
    shift = cfg.tremor_mm * tremor[:, 3:]
    if cfg.wobble_deg > 0 or cfg.wobble_mm > 0:  # no draw when off: the earlier sweeps stay exact
        wobble = band_noise(rng, n_frames, 6, cfg.wobble_hz)
        rot = rot + np.deg2rad(cfg.wobble_deg) * wobble[:, :3]
        shift = shift + cfg.wobble_mm * wobble[:, 3:]
    if cfg.lean_deg[1] > 0:
        rot = rot + drag_tilt(
            speed * direction, base, float(rng.uniform(*cfg.lean_deg)), cfg.lean_lag_s, protocol.plane
        )
    if cfg.habit_tilt_deg[1] > 0:  # constant over the sweep, towards the elbow whatever the direction
        habit = np.deg2rad(float(rng.uniform(*cfg.habit_tilt_deg)))
        rot = rot + habit * tilt_axis(protocol.plane)[None, :]
    poses_q = nominal @ _about_point(rot, shift, np.asarray(face_centre, dtype=np.float64))
    poses = phantom.world_from_q[None] @ poses_q

    # motion blur of rapid frames: sub-frame poses spread over +-0.4 of the steps to the neighbours
    sub_poses = {}
    taus = np.linspace(-0.4, 0.4, BLUR_SUBFRAMES)
    for iv in intervals:
        if iv.kind != "rapid_motion":
            continue
        for i in iv.frames:
            subs = []
            for tau in taus:
                j = i - 1 if tau < 0 else min(i + 1, n_frames - 1)
                rel = np.linalg.inv(poses[i]) @ poses[j]
                subs.append(poses[i] @ _partial(rel, abs(tau)))
            sub_poses[i] = np.stack(subs)

    return Sweep(
        protocol=protocol,
        poses=poses,
        sub_poses=sub_poses,
        events=event_labels(intervals, n_frames),
        effects=frame_effects(intervals, n_frames),
        intervals=intervals,
        path_speed=speed,
        base_speed=base,
    )
