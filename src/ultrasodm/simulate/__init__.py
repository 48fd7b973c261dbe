"""Built-in synthetic TUS-REC dataset: forearm phantoms, speckle, protocols, events, rendering.

Writing a dataset (the ``simulate_dataset`` rule)::

    from ultrasodm.simulate import simulate_dataset
    simulate_dataset("results/data/synthetic", config["simulate"])   # training layout + sim_params.json

Re-rendering what the probe sees at any pose (closed-loop reacquisition)::

    from ultrasodm.simulate import load_phantom, render
    from ultrasodm.data import io
    S, C = io.read_calib(root + "/calib_matrix.csv")
    frames, tforms = io.read_scan(root + "/frames_transfs/003/LH_Par_C_DtP.h5")
    phantom = load_phantom(root, "003")                  # rebuilt from sim_params.json (seeded)
    poses = tforms @ C                                   # image mm -> world, [K, 4, 4]
    again = render(phantom, poses, frames.shape[1:], S)   # uint8 [K, H, W], no acquisition events

With ``tracker_noise_mm: 0`` the re-rendered frames equal the stored event-free frames exactly; with
tracker noise they are the frames at the (slightly wrong) measured poses.

Modules: ``config`` (settings, TUS-REC calibration), ``probe`` (fan geometry), ``phantom`` (per-subject
anatomy as signed distances), ``speckle`` (scatterers * PSF volume), ``render`` (B-mode frames),
``trajectory`` (protocols, sweeps, tremor), ``events`` (injected events, codes ``EVENT_NAMES``),
``landmarks``, ``dataset`` (files), ``overview`` (figure of the data).
"""

from ultrasodm.simulate.config import C_TUSREC, S_FULL, SimConfig, scaled_S
from ultrasodm.simulate.dataset import (
    SIM_PARAMS_FILE,
    load_phantom,
    read_sim_params,
    scan_sweep,
    simulate_dataset,
    simulate_scan,
)
from ultrasodm.simulate.events import EVENT_CODES, EVENT_NAMES, EVENT_PROMPTS
from ultrasodm.simulate.phantom import LABELS, Phantom, make_phantom
from ultrasodm.simulate.render import FrameEffects, RenderMaps, render
from ultrasodm.simulate.trajectory import PROTOCOL_ORDER, Protocol, protocols_for_subject, simulate_sweep

__all__ = [
    "C_TUSREC",
    "S_FULL",
    "SimConfig",
    "scaled_S",
    "SIM_PARAMS_FILE",
    "load_phantom",
    "read_sim_params",
    "simulate_dataset",
    "simulate_scan",
    "scan_sweep",
    "EVENT_CODES",
    "EVENT_NAMES",
    "EVENT_PROMPTS",
    "LABELS",
    "Phantom",
    "make_phantom",
    "FrameEffects",
    "RenderMaps",
    "render",
    "PROTOCOL_ORDER",
    "Protocol",
    "protocols_for_subject",
    "simulate_sweep",
]
