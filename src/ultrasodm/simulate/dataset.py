"""Write the synthetic dataset in the TUS-REC training layout, and rebuild its phantoms later.

``simulate_dataset(root, cfg_simulate, seed)`` writes::

    <root>/frames_transfs/<sub>/<scan>.h5   'frames' uint8 [N,H,W], 'tforms' [N,4,4], 'sim_events' uint8 [N]
    <root>/landmarks/landmark_<sub>.h5      one int64 [L,3] dataset per scan
    <root>/calib_matrix.csv                 TUS-REC S (rescaled to the rendered size) and C
    <root>/sim_params.json                  the simulator settings, to rebuild any phantom

with ``tforms[i] = P_i . C^-1 (. tracker noise)``, P_i the true image-mm -> world pose of frame i, so
the TUS-REC label maths gives ``C^-1 T_0^-1 T_i C = P_0^-1 P_i``. Every random choice derives from
the seed, the subject index and the protocol (numpy ``SeedSequence`` keys), so the same seed gives
byte-identical files, and a scan does not change when others are added.
"""

from __future__ import annotations

import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import set_threads, write_json
from ultrasodm.data import io
from ultrasodm.simulate.config import C_TUSREC, SimConfig, scaled_S
from ultrasodm.simulate.landmarks import pick_landmarks
from ultrasodm.simulate.phantom import Phantom, make_phantom
from ultrasodm.simulate.probe import fan_geometry
from ultrasodm.simulate.render import FrameEffects, render
from ultrasodm.simulate.speckle import build_speckle_volumes
from ultrasodm.simulate.trajectory import PROTOCOL_ORDER, Protocol, Sweep, protocols_for_subject, simulate_sweep

SIM_PARAMS_FILE = "sim_params.json"
SIM_FORMAT = "ultrasodm.simulate"
SIM_VERSION = 1


@dataclass
class SimulatedScan:
    frames: np.ndarray  # uint8 (N, H, W)
    tforms: np.ndarray  # float64 (N, 4, 4) tracker poses as stored
    events: np.ndarray  # uint8 (N,)
    landmarks: np.ndarray  # int64 (L, 3)
    sweep: Sweep  # true poses and the scheduled events


def subject_name(subject_index: int) -> str:
    return f"{int(subject_index):03d}"


def _scan_rng(seed: int, subject_index: int, protocol: Protocol) -> np.random.Generator:
    index = [p.name for p in PROTOCOL_ORDER].index(protocol.name)
    return np.random.default_rng([int(seed), int(subject_index), index, 0x5CA9])


def tracker_noise(rng: np.random.Generator, n: int, noise_mm: float) -> np.ndarray:
    """(n, 4, 4) small rigid perturbations of the tracked tool pose: ~``noise_mm`` RMS translation
    and the same size of rotation at a 100 mm lever arm. Rotations stay exactly orthonormal."""
    out = np.tile(np.eye(4), (n, 1, 1))
    if noise_mm <= 0:
        return out
    sigma = noise_mm / np.sqrt(3.0)
    out[:, :3, :3] = Rotation.from_rotvec(rng.normal(0.0, sigma / 100.0, size=(n, 3))).as_matrix()
    out[:, :3, 3] = rng.normal(0.0, sigma, size=(n, 3))
    return out


def simulate_scan(phantom: Phantom, protocol: Protocol, cfg: SimConfig, rng: np.random.Generator) -> SimulatedScan:
    """Trajectory, frames (events included), stored tracker poses and landmarks of one scan."""
    size = tuple(cfg.image_size)
    S = scaled_S(size)
    geo = fan_geometry(size, S)
    sweep = simulate_sweep(phantom, protocol, cfg.n_frames, cfg, rng, geo.face_centre)
    frames, maps = render(phantom, sweep.poses, size, S, effects=sweep.effects, return_maps=True)
    if sweep.sub_poses:  # rapid-motion frames: average of sub-frame slices along the motion
        blurred = sorted(sweep.sub_poses)
        eff = sweep.effects
        sub_effects = FrameEffects(
            gain=eff.gain[blurred], wedge_side=eff.wedge_side[blurred], wedge_frac=eff.wedge_frac[blurred]
        )
        frames[blurred] = render(phantom, np.stack([sweep.sub_poses[i] for i in blurred]), size, S, effects=sub_effects)
    tforms = sweep.poses @ np.linalg.inv(C_TUSREC)[None] @ tracker_noise(rng, cfg.n_frames, cfg.tracker_noise_mm)
    landmarks = pick_landmarks(rng, maps.label, maps.transmission, sweep.events, cfg.landmarks_per_scan)
    return SimulatedScan(frames=frames, tforms=tforms, events=sweep.events, landmarks=landmarks, sweep=sweep)


def scan_sweep(phantom: Phantom, protocol: Protocol, cfg: SimConfig, subject_index: int) -> Sweep:
    """The true trajectory (and scheduled events) of one simulated scan, rebuilt from the seeds
    ``simulate_dataset`` used for it, without rendering: the poses before tracker noise."""
    size = tuple(cfg.image_size)
    face = fan_geometry(size, scaled_S(size)).face_centre
    rng = _scan_rng(cfg.seed_of(subject_index), subject_index, protocol)
    return simulate_sweep(phantom, protocol, cfg.n_frames, cfg, rng, face)


def _make_subject_phantom(cfg: SimConfig, k: int) -> Phantom:
    return make_phantom(
        cfg.seed_of(k),
        k,
        cfg.psf_fwhm_mm,
        cfg.dynamic_range_db,
        cfg.bone_rise,
        cfg.tendon_echo,
        cfg.consistent_pennation,
    )


def _simulate_subject(root: str, cfg: SimConfig, k: int) -> tuple[str, list[str], int]:
    """Render and write one subject's scans and landmark file -> (subject, scan names, event frames)."""
    sub = subject_name(k)
    phantom = _make_subject_phantom(cfg, k)
    landmarks, scans, n_events = {}, [], 0
    for protocol in protocols_for_subject(k, cfg.scans_per_subject, cfg.protocol_design):
        scan = simulate_scan(phantom, protocol, cfg, _scan_rng(cfg.seed_of(k), k, protocol))
        io.write_scan(
            Path(root) / "frames_transfs" / sub / f"{protocol.name}.h5",
            scan.frames,
            scan.tforms,
            extra={io.EVENTS_KEY: scan.events},
        )
        landmarks[protocol.name] = scan.landmarks
        scans.append(protocol.name)
        n_events += int(np.count_nonzero(scan.events))
    io.write_landmarks(Path(root) / "landmarks" / f"landmark_{sub}.h5", landmarks)
    return sub, scans, n_events


def simulate_dataset(
    root, cfg_simulate: dict | SimConfig | None = None, seed: int | None = None, workers: int = 1, verbose: bool = True
) -> dict:
    """Simulate the whole dataset into ``root`` (training layout). Returns a small summary
    (scans, frames, seconds, bytes). ``seed`` overrides ``cfg_simulate['seed']`` when given.

    ``workers`` > 1 renders that many subjects at once, each with single-threaded torch operations:
    the tensors of a frame chunk are small, so whole subjects in parallel beat threads sharing each
    small operation (which stalls badly when the machine is busy); it sets torch to one thread for
    this process (``ultrasodm.core.utils.set_threads(1)``). Files do not depend on ``workers``.
    """
    t0 = time.perf_counter()
    cfg = cfg_simulate if isinstance(cfg_simulate, SimConfig) else SimConfig.from_dict(cfg_simulate)
    if seed is not None:
        cfg = replace(cfg, seed=int(seed))
    root = Path(root)
    io.write_calib(root / io.CALIB_FILE, scaled_S(cfg.image_size), C_TUSREC)
    subjects, n_events = {}, 0

    def done(result):
        nonlocal n_events
        sub, scans, events = result
        k = int(sub)
        subjects[sub] = {"subject_index": k, "scans": scans, "seed": cfg.seed_of(k), "held_out": cfg.is_held_out(k)}
        n_events += events
        if verbose:
            print(f"simulate: subject {sub}: {', '.join(scans)} ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)

    if workers <= 1:
        for k in range(cfg.total_subjects):
            done(_simulate_subject(str(root), cfg, k))
    else:
        # Python threads, each running single-threaded torch operations (torch releases the GIL
        # inside an operation): no process start-up, no fork of a process that holds torch.
        set_threads(1)
        S = fan_geometry(cfg.image_size, scaled_S(cfg.image_size)).S
        for seed in sorted({cfg.seed_of(k) for k in range(cfg.total_subjects)}):
            build_speckle_volumes(seed, cfg.psf_fwhm_mm, S)
        with ThreadPoolExecutor(max_workers=int(workers)) as pool:
            for result in pool.map(lambda k: _simulate_subject(str(root), cfg, k), range(cfg.total_subjects)):
                done(result)
    write_json(
        root / SIM_PARAMS_FILE,
        {
            "format": SIM_FORMAT,
            "version": SIM_VERSION,
            "config": cfg.to_dict(),
            "subjects": dict(sorted(subjects.items())),
            "held_out_subjects": sorted(s for s, v in subjects.items() if v["held_out"]),
        },
    )
    n_bytes = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    n_scans = cfg.total_subjects * cfg.scans_per_subject
    summary = {
        "scans": n_scans,
        "frames": n_scans * cfg.n_frames,
        "event_frames": n_events,
        "seconds": round(time.perf_counter() - t0, 2),
        "bytes": n_bytes,
    }
    if verbose:
        print(f"simulate: {summary}", file=sys.stderr)
    return summary


def read_sim_params(root) -> dict:
    """The ``sim_params.json`` of a simulated dataset root (DataError if it is not one)."""
    path = Path(root) / SIM_PARAMS_FILE
    if not path.exists():
        raise DataError(f"{path}: not found (the dataset root was not written by ultrasodm.simulate)")
    try:
        params = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{path}: cannot read simulator parameters ({exc})") from None
    if params.get("format") != SIM_FORMAT or params.get("version") != SIM_VERSION:
        raise DataError(
            f"{path}: unsupported simulator parameters (format {params.get('format')!r}, "
            f"version {params.get('version')!r}; expected {SIM_FORMAT!r} {SIM_VERSION})"
        )
    return params


def load_phantom(root_or_cfg, subject) -> Phantom:
    """Rebuild subject ``subject`` ("003" or 3) of a simulated dataset, deterministically.

    ``root_or_cfg``: the dataset root (its ``sim_params.json`` is read), a ``simulate`` config dict or
    a ``SimConfig``. ``render(load_phantom(root, "003"), tforms @ C, image_size, S)`` re-renders the
    frames of a scan (without its acquisition events) at any pose.
    """
    if isinstance(root_or_cfg, SimConfig):
        cfg = root_or_cfg
    elif isinstance(root_or_cfg, dict):
        cfg = SimConfig.from_dict(root_or_cfg)
    else:
        params = read_sim_params(root_or_cfg)
        cfg = SimConfig.from_dict(params["config"])
        if subject_name(int(subject)) not in params["subjects"]:
            raise DataError(
                f"{Path(root_or_cfg) / SIM_PARAMS_FILE}: no subject {subject_name(int(subject))} "
                f"(subjects: {', '.join(sorted(params['subjects']))})"
            )
    return _make_subject_phantom(cfg, int(subject))
