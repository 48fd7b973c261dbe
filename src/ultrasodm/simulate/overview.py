"""Figure "a look at the data": a few frames beside their scans' 3-D trajectories.

Works on any dataset root the loader reads (synthetic or real TUS-REC). Examples are scans of
different protocols (plane x path when the names follow TUS-REC2024); on synthetic data one of them
shows a frame during an injected event, named in its title. Trajectories are drawn in world
(tracker camera) millimetres: the path of the frame centre, the outline of every k-th frame (its four
corners, P_i S p with P_i = tforms[i] C) and, in red, the frame shown above it.
"""

from __future__ import annotations

import numpy as np

from ultrasodm.core.geometry import image_points
from ultrasodm.core.utils import atomic_path
from ultrasodm.data import io
from ultrasodm.simulate.events import EVENT_NAMES

EVENT_PREFERENCE = (2, 1, 4, 5, 3)  # poor_contact shows best in a still frame, then rapid_motion, slips, gain


def _pick_examples(refs: list[io.ScanRef], n: int) -> list[io.ScanRef]:
    """Up to n scans with distinct (plane, path), then distinct names, in sorted order."""

    def kind(ref):
        parts = ref.scan.split("_")
        return tuple(parts[1:3]) if len(parts) == 4 else (ref.scan,)

    chosen, kinds = [], set()
    for ref in refs:
        if kind(ref) not in kinds:
            chosen.append(ref)
            kinds.add(kind(ref))
        if len(chosen) == n:
            return chosen
    for ref in refs:
        if ref not in chosen and len(chosen) < n:
            chosen.append(ref)
    return chosen


def _event_frame(events: np.ndarray | None) -> tuple[int, int] | None:
    """(frame, code) in the middle of the first event of the preferred kind, or None."""
    if events is None:
        return None
    for code in EVENT_PREFERENCE:
        idx = np.flatnonzero(events == code)
        if len(idx):
            run = idx[: np.argmax(np.diff(np.r_[idx, idx[-1] + 2]) > 1) + 1]  # first contiguous run
            return int(run[len(run) // 2]), code
    return None


def _quiet_middle(events: np.ndarray | None, n: int) -> int:
    """The event-free frame nearest the middle of the scan (the middle one on real data)."""
    if events is None or not (events == 0).any():
        return n // 2
    quiet = np.flatnonzero(events == 0)
    return int(quiet[np.argmin(np.abs(quiet - n // 2))])


def plot_data_overview(root, png, pdf=None, n_examples: int = 4) -> None:
    """Write the overview figure of the dataset at ``root`` to ``png`` (and ``pdf``)."""
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib

    matplotlib.use("Agg")
    # here, not at the top: matplotlib loads only for the callers that need it
    import matplotlib.pyplot as plt

    refs = io.list_scans(root)
    S, C = io.read_calib(io.calib_path(root))
    examples = _pick_examples(refs, n_examples)
    scans = [io.load_scan(ref) for ref in examples]
    # the event example: the first chosen scan that has an event, else any scan that has one
    event_pick = {}
    for i, scan in enumerate(scans):
        hit = _event_frame(scan.events)
        if hit:
            event_pick[i] = hit
            break
    else:
        for ref in refs:
            if ref in examples:
                continue
            scan = io.load_scan(ref)
            hit = _event_frame(scan.events)
            if hit:
                scans[-1], examples[-1] = scan, ref
                event_pick[len(scans) - 1] = hit
                break

    n = len(scans)
    fig = plt.figure(figsize=(3.6 * n, 6.4))
    for col, (ref, scan) in enumerate(zip(examples, scans)):
        N, H, W = scan.frames.shape
        frame, code = event_pick.get(col, (_quiet_middle(scan.events, N), 0))
        ax = fig.add_subplot(2, n, col + 1)
        sx, sy = S[0, 0], S[1, 1]
        ax.imshow(
            scan.frames[frame],
            cmap="gray",
            vmin=0,
            vmax=255,
            extent=(0.5 * sx, (W + 0.5) * sx, (H + 0.5) * sy, 0.5 * sy),
        )
        title = f"{ref.key}\nframe {frame} of {N}"
        if code:
            title += f" - event: {EVENT_NAMES[code]}"
        ax.set_title(title, fontsize=8, color="firebrick" if code else "black")
        ax.set_xlabel("x (mm)", fontsize=7)
        ax.set_ylabel("y, depth (mm)", fontsize=7)
        ax.tick_params(labelsize=6)

        P = scan.tforms @ C  # image mm -> world, (N, 4, 4)
        corners = (P @ (S @ image_points((H, W), "corners")))[:, :3]  # (N, 3, 4)
        centre = (P @ (S @ image_points((H, W), "centre")))[:, :3, 0]  # (N, 3)
        ax3 = fig.add_subplot(2, n, n + col + 1, projection="3d")
        ax3.plot(*centre.T, color="navy", lw=1.0, label="frame centre")
        ev = scan.events if scan.events is not None else np.zeros(N, dtype=np.uint8)
        if ev.any():
            ax3.scatter(*centre[ev > 0].T, s=3, color="orange", label="event frames")
        order = [0, 1, 3, 2, 0]  # corners (1,1), (W,1), (1,H), (W,H) -> closed outline
        for i in list(range(0, N, max(1, N // 8))) + [frame]:
            outline = corners[i][:, order]
            ax3.plot(*outline, color="firebrick" if i == frame else "grey", lw=1.2 if i == frame else 0.5)
        ax3.scatter(*centre[0], color="black", s=8)
        span = np.ptp(corners.transpose(1, 0, 2).reshape(3, -1), axis=1)
        ax3.set_box_aspect(np.maximum(span, 1e-3))
        ax3.set_xlabel("x (mm)", fontsize=6, labelpad=-8)
        ax3.set_ylabel("y (mm)", fontsize=6, labelpad=-8)
        ax3.set_zlabel("z (mm)", fontsize=6, labelpad=-8)
        ax3.tick_params(labelsize=5, pad=-3)
        ax3.set_title(f"trajectory ({N} frames, world mm)", fontsize=7)
        if col == 0:
            ax3.legend(fontsize=6, loc="upper left")
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, format="png", dpi=130)
    if pdf is not None:
        with atomic_path(pdf) as tmp:
            fig.savefig(tmp, format="pdf")
    plt.close(fig)
