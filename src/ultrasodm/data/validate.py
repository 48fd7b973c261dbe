"""Dataset validation: check every file of a TUS-REC dataset root before anything trusts it.

Each problem is one line ``path: what is wrong``. Scan-level problems can be skipped (the scan is
left out and listed with its reasons); dataset-level problems (no layout, bad calibration) always
fail. Only metadata, the poses, landmarks and the first/last frame are read, so a full TUS-REC
root (about 180 GB of frames) is validated in minutes.

Report (``results/validation/report.json``, docs/design.md)::

    {"root", "layout", "calib", "image_size", "min_frames", "subjects",
     "scans": [{"key", "subject", "scan", "path", "tforms_path", "n_frames"}],
     "skipped": [{"key", "path", "reason"}], "problems": [...], "warnings": [...]}
"""

from __future__ import annotations

import argparse
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ultrasodm.core.errors import DataError
from ultrasodm.core.utils import write_json
from ultrasodm.data import io

# max |R^T R - I|. Measured tracker poses are not exactly orthonormal (docs tusrec_format.md), so
# the default allows 1 % (a 0.5 % scale error of an axis); corrupted matrices are far off.
ORTHO_TOL = 1e-2  # default of config data.rotation_tol
LAST_ROW_TOL = 1e-6
N_EVENT_CODES = 6  # 0 none .. 5 slip_right (design.md)


@dataclass
class ScanCheck:
    ref: io.ScanRef
    n_frames: int | None = None
    image_size: tuple[int, int] | None = None
    problems: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- pure checks
def tforms_problems(tforms: np.ndarray, ortho_tol: float = ORTHO_TOL) -> list[str]:
    """What is wrong with a pose array (N, 4, 4); [] when it is fine. Frame indices are 0-based."""
    if tforms.ndim != 3 or tforms.shape[1:] != (4, 4):
        return [f"'tforms' must be [N,4,4], found {list(tforms.shape)}"]
    out = []
    finite = np.isfinite(tforms).all(axis=(1, 2))
    if not finite.all():
        out.append(
            f"'tforms' has non-finite values in {int((~finite).sum())} frames (first: frame {int(np.argmin(finite))})"
        )
        tforms = tforms[finite]
        if len(tforms) == 0:
            return out
    bad_row = np.abs(tforms[:, 3, :] - [0, 0, 0, 1]).max(axis=1) > LAST_ROW_TOL
    if bad_row.any():
        out.append(
            f"'tforms' last row is not (0, 0, 0, 1) in {int(bad_row.sum())} frames (first: frame {int(np.argmax(bad_row))})"
        )
    R = tforms[:, :3, :3]
    dev = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
    if (dev > ortho_tol).any():
        k = int(np.argmax(dev))
        out.append(
            f"'tforms' rotation not orthonormal in {int((dev > ortho_tol).sum())} frames "
            f"(worst: frame {k}, |R^T R - I| = {dev[k]:.3g} > {ortho_tol:g})"
        )
    det = np.linalg.det(R)
    if (det <= 0).any():
        out.append(
            f"'tforms' rotation has det <= 0 (a reflection) in {int((det <= 0).sum())} frames (first: frame {int(np.argmax(det <= 0))})"
        )
    return out


def landmark_problems(landmarks: np.ndarray, n_frames: int, image_size: tuple[int, int]) -> list[str]:
    """Rows (frame from 0, x from 1, y from 1): 1 <= frame < N, 1 <= x <= W, 1 <= y <= H."""
    H, W = image_size
    frame, x, y = landmarks[:, 0], landmarks[:, 1], landmarks[:, 2]
    out = []
    bad_f = (frame < 1) | (frame >= n_frames)
    if bad_f.any():
        out.append(
            f"{int(bad_f.sum())} landmarks with frame outside 1..{n_frames - 1} (first: row {int(np.argmax(bad_f))}, frame {int(frame[bad_f][0])})"
        )
    bad_xy = (x < 1) | (x > W) | (y < 1) | (y > H)
    if bad_xy.any():
        r = int(np.argmax(bad_xy))
        out.append(
            f"{int(bad_xy.sum())} landmarks outside the {H}x{W} image (first: row {r}, x={int(x[r])}, y={int(y[r])})"
        )
    return out


def calib_problems(S: np.ndarray, C: np.ndarray, ortho_tol: float = ORTHO_TOL) -> list[str]:
    out = []
    if np.abs(S - np.diag(np.diag(S))).max() > 0 or (np.diag(S)[:2] <= 0).any():
        out.append("S (pixel -> mm scaling) must be diagonal with positive x, y scales")
    if np.abs(C[3] - [0, 0, 0, 1]).max() > LAST_ROW_TOL:
        out.append("C last row is not (0, 0, 0, 1)")
    R = C[:3, :3]
    dev = np.abs(R.T @ R - np.eye(3)).max()
    if dev > ortho_tol or np.linalg.det(R) <= 0:
        out.append(f"C is not rigid (|R^T R - I| = {dev:.3g}, det = {np.linalg.det(R):.3g})")
    return out


# --------------------------------------------------------------------------- file checks
def _check_frames_file(chk: ScanCheck) -> None:
    path = chk.ref.frames_path
    try:
        with h5py.File(path, "r") as f:
            if "frames" not in f or not isinstance(f["frames"], h5py.Dataset):
                chk.problems.append(f"{path}: missing dataset 'frames'")
                return
            ds = f["frames"]
            if ds.ndim != 3 or ds.dtype != np.uint8:
                chk.problems.append(f"{path}: 'frames' must be uint8 [N,H,W], found {ds.dtype} {list(ds.shape)}")
                return
            chk.n_frames, chk.image_size = int(ds.shape[0]), (int(ds.shape[1]), int(ds.shape[2]))
            if chk.n_frames:
                ds[0], ds[-1]  # a truncated file fails here, not in training
            if io.EVENTS_KEY in f:
                ev = f[io.EVENTS_KEY][()]
                if (
                    ev.shape != (chk.n_frames,)
                    or not np.issubdtype(ev.dtype, np.integer)
                    or ev.min() < 0
                    or ev.max() >= N_EVENT_CODES
                ):
                    chk.problems.append(
                        f"{path}: '{io.EVENTS_KEY}' must be integer codes 0..{N_EVENT_CODES - 1} of shape [{chk.n_frames}]"
                    )
    except OSError as exc:
        chk.problems.append(f"{path}: cannot open or read as HDF5 ({exc})")


def _check_tforms_file(chk: ScanCheck) -> None:
    path = chk.ref.tforms_path
    try:
        with h5py.File(path, "r") as f:
            if "tforms" not in f or not isinstance(f["tforms"], h5py.Dataset):
                chk.problems.append(f"{path}: missing dataset 'tforms'")
                return
            tforms = f["tforms"][()]
    except OSError as exc:
        if path != chk.ref.frames_path:  # same file: already reported once
            chk.problems.append(f"{path}: cannot open or read as HDF5 ({exc})")
        return
    if not np.issubdtype(tforms.dtype, np.number):
        chk.problems.append(f"{path}: 'tforms' must be numeric, found {tforms.dtype}")
        return
    chk.problems += [f"{path}: {p}" for p in tforms_problems(tforms.astype(np.float64))]
    if chk.n_frames is not None and tforms.ndim >= 1 and len(tforms) != chk.n_frames:
        chk.problems.append(f"{path}: 'tforms' has {len(tforms)} rows, 'frames' has {chk.n_frames}")


def _check_landmarks(root: Path, checks: list[ScanCheck], problems: list[str], warnings: list[str]) -> None:
    by_file: dict[Path, list[ScanCheck]] = defaultdict(list)
    for chk in checks:
        if chk.ref.landmarks_path is not None:
            by_file[chk.ref.landmarks_path].append(chk)
    for lm_path, subject_checks in sorted(by_file.items()):
        try:
            landmarks = io.read_landmarks(lm_path)
        except DataError as exc:  # the whole file is unusable: every scan of the subject is affected
            for chk in subject_checks:
                chk.problems.append(str(exc))
            continue
        scans = {chk.ref.scan for chk in subject_checks}
        for extra in sorted(set(landmarks) - scans):
            warnings.append(f"{lm_path}: landmarks '{extra}' belong to no scan")
        for chk in subject_checks:
            if chk.ref.scan not in landmarks:
                warnings.append(f"{lm_path}: no landmarks for scan '{chk.ref.scan}'")
            elif chk.n_frames is not None and chk.image_size is not None:
                chk.problems += [
                    f"{lm_path}: '{chk.ref.scan}': {p}"
                    for p in landmark_problems(landmarks[chk.ref.scan], chk.n_frames, chk.image_size)
                ]


def validate_dataset(root, min_frames: int = 16, skip_bad: bool = False, ortho_tol: float = ORTHO_TOL) -> dict:
    """Check every file under ``root``; return the report dict (``report["problems"]`` empty = valid).

    With ``skip_bad`` a scan with problems goes to ``skipped`` instead of ``problems``.
    Raises nothing for bad data (only for programming errors).
    """
    root = Path(root)
    report = {
        "root": str(root),
        "layout": None,
        "rotation_tol": float(ortho_tol),
        "calib": None,
        "image_size": None,
        "min_frames": int(min_frames),
        "subjects": [],
        "scans": [],
        "skipped": [],
        "problems": [],
        "warnings": [],
    }
    problems: list[str] = report["problems"]
    try:
        report["layout"] = io.detect_layout(root)
        refs, inventory_problems = io.scan_inventory(root)
    except DataError as exc:
        problems.append(str(exc))
        return report
    problems += inventory_problems
    report["subjects"] = sorted({ref.subject for ref in refs})  # all found, valid or not (stable folds)

    calib = io.calib_path(root)
    report["calib"] = str(calib)
    try:
        S, C = io.read_calib(calib)
        problems += [f"{calib}: {p}" for p in calib_problems(S, C, ortho_tol)]
    except DataError as exc:
        problems.append(str(exc))

    checks = [ScanCheck(ref) for ref in refs]
    for chk in checks:
        chk.problems += io.missing_files(chk.ref)
        if chk.problems:
            continue
        _check_frames_file(chk)
        _check_tforms_file(chk)
        if chk.n_frames is not None and chk.n_frames < min_frames:
            chk.problems.append(
                f"{chk.ref.frames_path}: {chk.n_frames} frames, fewer than the {min_frames} the window needs"
            )
    _check_landmarks(root, checks, problems, report["warnings"])

    # One calibration S serves the whole dataset, so every scan must share one image size:
    # the most common size is taken as the dataset's, the others are problems.
    sizes = [chk.image_size for chk in checks if chk.image_size is not None]
    if sizes:
        common = max(set(sizes), key=lambda s: (sizes.count(s), s))
        report["image_size"] = list(common)
        for chk in checks:
            if chk.image_size is not None and chk.image_size != common:
                chk.problems.append(
                    f"{chk.ref.frames_path}: frames are {chk.image_size[0]}x{chk.image_size[1]}, "
                    f"the dataset's are {common[0]}x{common[1]}"
                )

    for chk in checks:
        if not chk.problems:
            report["scans"].append(
                {
                    "key": chk.ref.key,
                    "subject": chk.ref.subject,
                    "scan": chk.ref.scan,
                    "path": str(chk.ref.frames_path),
                    "tforms_path": str(chk.ref.tforms_path),
                    "n_frames": chk.n_frames,
                }
            )
        elif skip_bad:
            report["skipped"].append(
                {"key": chk.ref.key, "path": str(chk.ref.frames_path), "reason": "; ".join(chk.problems)}
            )
        else:
            problems += chk.problems
    if not report["scans"] and not problems:
        problems.append(f"{root}: no valid scans")
    return report


def validated_refs(report: dict) -> list[io.ScanRef]:
    """The valid scans of a validation report, as ScanRefs (in the report's sorted order)."""
    refs = {ref.key: ref for ref in io.scan_inventory(report["root"])[0]}
    out = []
    for entry in report["scans"]:
        if entry["key"] not in refs:
            raise DataError(f"{report['root']}: scan {entry['key']} of the validation report is gone; rerun validation")
        out.append(refs[entry["key"]])
    return out


def run_validation(
    root, report_path, min_frames: int = 16, skip_bad: bool = False, ortho_tol: float = ORTHO_TOL
) -> dict:
    """Workflow entry point: write the report when the dataset is usable, else raise one DataError
    whose message holds one line per problem (nothing is written, so the run stops here)."""
    report = validate_dataset(root, min_frames=min_frames, skip_bad=skip_bad, ortho_tol=ortho_tol)
    if report["problems"]:
        raise DataError("\n".join(report["problems"]))
    write_json(report_path, report)
    return report


# --------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("root", help="dataset root (training or validation/test layout)")
    parser.add_argument("--window", type=int, default=16, help="minimum frames per scan (default 16)")
    parser.add_argument(
        "--skip-bad", action="store_true", help="skip bad scans (listed in the report) instead of failing"
    )
    parser.add_argument("--report", help="write the JSON report here (also when problems are found)")
    parser.add_argument(
        "--rotation-tol",
        type=float,
        default=ORTHO_TOL,
        help=f"largest |R^T R - I| accepted for a pose (default {ORTHO_TOL:g})",
    )


def main(args: argparse.Namespace) -> int:

    report = validate_dataset(args.root, min_frames=args.window, skip_bad=args.skip_bad, ortho_tol=args.rotation_tol)
    if args.report:
        write_json(args.report, report)
    for line in report["problems"]:
        print(line, file=sys.stderr)
    for s in report["skipped"]:
        print(f"skipped {s['reason']}", file=sys.stderr)
    print(
        f"{args.root}: {len(report['scans'])} valid scans, {len(report['skipped'])} skipped, "
        f"{len(report['problems'])} problems"
    )
    return 1 if report["problems"] else 0
