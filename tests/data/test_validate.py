"""Dataset validation: one test per class of bad input, skipping, and the `ultrasodm validate` CLI."""

import json
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from testkit.tinydata import C_TUSREC, make_tiny_dataset, tiny_S
from ultrasodm.core.errors import DataError
from ultrasodm.data import io
from ultrasodm.data.validate import run_validation, validate_dataset

SCAN = "frames_transfs/001/LH_Par_L_DtP.h5"
LANDMARKS = "landmarks/landmark_001.h5"


@pytest.fixture(scope="module")
def clean_root(tmp_path_factory):
    return make_tiny_dataset(tmp_path_factory.mktemp("clean") / "data", n_subjects=3, n_frames=20)


@pytest.fixture
def root(clean_root, tmp_path):
    return shutil.copytree(clean_root, tmp_path / "data")


def rewrite_scan(path, frames=None, tforms=None, drop=None):
    old_f, old_t = io.read_scan(path)
    io.write_scan(path, old_f if frames is None else frames, old_t if tforms is None else tforms)
    if drop:
        with h5py.File(path, "a") as f:
            del f[drop]


def modify_tforms(path, fn):
    f, t = io.read_scan(path)
    fn(t)
    io.write_scan(path, f, t)


def set_landmark(root, row, scan="LH_Par_L_DtP"):
    lm = io.read_landmarks(root / LANDMARKS)
    lm[scan][0] = row
    io.write_landmarks(root / LANDMARKS, lm)


def test_clean_dataset_is_valid(clean_root):
    report = validate_dataset(clean_root, min_frames=16)
    assert report["problems"] == [] and report["skipped"] == []
    assert [s["key"] for s in report["scans"]][:2] == ["sub000__LH_Par_L_DtP", "sub000__RH_Per_C_PtD"]
    assert report["subjects"] == ["000", "001", "002"] and report["image_size"] == [24, 32]
    assert report["layout"] == "train" and all(s["n_frames"] == 20 for s in report["scans"])


def _flip_det(t):
    t[:, :3, 0] *= -1  # a reflection: orthonormal columns, det -1


BREAKERS = {
    "not hdf5": (SCAN, lambda r: (r / SCAN).write_bytes(b"garbage"), "cannot open"),
    "missing tforms": (SCAN, lambda r: rewrite_scan(r / SCAN, drop="tforms"), "missing dataset 'tforms'"),
    "missing frames": (SCAN, lambda r: rewrite_scan(r / SCAN, drop="frames"), "missing dataset 'frames'"),
    "frames float": (
        SCAN,
        lambda r: _write_raw(r / SCAN, frames=np.zeros((20, 24, 32), np.float32)),
        "must be uint8 [N,H,W]",
    ),
    "frames 2-D": (SCAN, lambda r: _write_raw(r / SCAN, frames=np.zeros((20, 24), np.uint8)), "must be uint8 [N,H,W]"),
    "tforms shape": (SCAN, lambda r: _write_raw(r / SCAN, tforms=np.zeros((20, 3, 4))), "must be [N,4,4]"),
    "tforms nan": (SCAN, lambda r: modify_tforms(r / SCAN, lambda t: t.__setitem__((5, 0, 3), np.nan)), "non-finite"),
    "last row": (SCAN, lambda r: modify_tforms(r / SCAN, lambda t: t.__setitem__((3, 3, 0), 0.5)), "last row"),
    "not orthonormal": (
        SCAN,
        lambda r: modify_tforms(r / SCAN, lambda t: t.__setitem__((7, 0, 0), t[7, 0, 0] * 1.05)),
        "not orthonormal",
    ),
    "reflection": (SCAN, lambda r: modify_tforms(r / SCAN, _flip_det), "det <= 0"),
    "count mismatch": (
        SCAN,
        lambda r: _write_raw(r / SCAN, tforms=io.read_scan(r / SCAN)[1][:19]),
        "has 19 rows, 'frames' has 20",
    ),
    "too few frames": (
        SCAN,
        lambda r: rewrite_scan(r / SCAN, *[a[:10] for a in io.read_scan(r / SCAN)]),
        "fewer than the 16",
    ),
    "image size": (
        SCAN,
        lambda r: rewrite_scan(r / SCAN, frames=np.zeros((20, 30, 32), np.uint8)),
        "the dataset's are 24x32",
    ),
    "calib lines": ("calib_matrix.csv", lambda r: _truncate_calib(r), "10 lines"),
    "calib not rigid": (
        "calib_matrix.csv",
        lambda r: io.write_calib(r / "calib_matrix.csv", tiny_S(), C_TUSREC * [[2], [1], [1], [1]]),
        "C is not rigid",
    ),
    "landmark outside": (LANDMARKS, lambda r: set_landmark(r, [3, 33, 5]), "outside the 24x32 image"),
    "landmark frame 0": (LANDMARKS, lambda r: set_landmark(r, [0, 3, 5]), "frame outside 1..19"),
    "landmark frame N": (LANDMARKS, lambda r: set_landmark(r, [20, 3, 5]), "frame outside 1..19"),
    "landmarks shape": (
        LANDMARKS,
        lambda r: io.write_landmarks(r / LANDMARKS, {"LH_Par_L_DtP": np.zeros((0, 3))}) or _write_lm_raw(r),
        "[L,3]",
    ),
}


def _write_raw(path, frames=None, tforms=None):
    """Write datasets exactly as given (io.write_scan refuses bad shapes)."""
    old_f, old_t = io.read_scan(path)
    with h5py.File(path, "w") as f:
        f["frames"] = old_f if frames is None else frames
        f["tforms"] = old_t if tforms is None else tforms


def _truncate_calib(root):
    p = root / "calib_matrix.csv"
    p.write_text("\n".join(p.read_text().splitlines()[:8]) + "\n")


def _write_lm_raw(root):
    with h5py.File(root / LANDMARKS, "w") as f:
        f["LH_Par_L_DtP"] = np.zeros((4, 2), np.int64)


@pytest.mark.parametrize("name", list(BREAKERS))
def test_each_bad_input_is_named(root, name):
    rel, breaker, phrase = BREAKERS[name]
    breaker(root)
    report = validate_dataset(root, min_frames=16)
    hits = [p for p in report["problems"] if p.startswith(str(root / rel) + ":")]
    assert hits, report["problems"]
    assert any(phrase in p for p in hits), hits
    assert all("\n" not in p for p in report["problems"])


def test_eval_layout_missing_file_and_valid(tmp_path):
    root = make_tiny_dataset(tmp_path / "v", n_subjects=2, layout="eval", first_subject=50)
    assert validate_dataset(root, min_frames=16)["problems"] == []
    (root / "frames" / "050" / "RH_Per_C_PtD.h5").unlink()
    problems = validate_dataset(root, min_frames=16)["problems"]
    assert problems == [f"{root / 'frames' / '050' / 'RH_Per_C_PtD.h5'}: file not found (scan sub050__RH_Per_C_PtD)"]


def test_skip_bad_scans_lists_reasons(root):
    BREAKERS["tforms nan"][1](root)
    BREAKERS["landmark frame 0"][1](root)  # the same scan, a second reason
    rel2 = "frames_transfs/002/RH_Per_C_PtD.h5"
    modify_tforms(root / rel2, _flip_det)
    report = validate_dataset(root, min_frames=16, skip_bad=True)
    assert report["problems"] == []
    skipped = {s["key"]: s for s in report["skipped"]}
    assert set(skipped) == {"sub001__LH_Par_L_DtP", "sub002__RH_Per_C_PtD"}
    assert (
        "non-finite" in skipped["sub001__LH_Par_L_DtP"]["reason"]
        and "frame outside" in skipped["sub001__LH_Par_L_DtP"]["reason"]
    )
    assert len(report["scans"]) == 4 and report["subjects"] == ["000", "001", "002"]
    # dataset-level problems are not skippable
    _truncate_calib(root)
    assert validate_dataset(root, min_frames=16, skip_bad=True)["problems"]


def test_run_validation_raises_every_line_and_writes_nothing(root, tmp_path):
    BREAKERS["reflection"][1](root)
    BREAKERS["calib lines"][1](root)
    out = tmp_path / "report.json"
    with pytest.raises(DataError) as exc:
        run_validation(root, out)
    assert len(str(exc.value).splitlines()) == 2
    assert not out.exists()
    root2 = make_tiny_dataset(tmp_path / "ok", n_subjects=2)
    run_validation(root2, out)
    assert len(json.loads(out.read_text())["scans"]) == 4


def test_cli_names_every_broken_file_without_traceback(root, tmp_path):
    for name in ["not hdf5", "calib not rigid"]:
        BREAKERS[name][1](root)
    set_landmark(root, [3, 1, 25], scan="RH_Per_C_PtD")  # another scan of the same subject
    other = root / "frames_transfs" / "002" / "RH_Per_C_PtD.h5"
    modify_tforms(other, lambda t: t.__setitem__((1, 3, 2), 1.0))
    report_path = tmp_path / "rep.json"
    cmd = [
        sys.executable,
        "-c",
        "import sys; from ultrasodm.cli import main; sys.exit(main())",
        "validate",
        str(root),
        "--window",
        "16",
        "--report",
        str(report_path),
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    assert "Traceback" not in res.stderr + res.stdout
    lines = res.stderr.splitlines()
    for path in [root / SCAN, root / LANDMARKS, root / "calib_matrix.csv", other]:
        assert any(line.startswith(f"{path}: ") for line in lines), (path, lines)
    assert len(json.loads(report_path.read_text())["problems"]) == len(lines)
    # the same with --skip-bad still fails because of the calibration, and lists the skipped scans
    res = subprocess.run(cmd + ["--skip-bad"], capture_output=True, text=True, timeout=120)
    assert res.returncode != 0
    rep = json.loads(report_path.read_text())
    assert {s["key"] for s in rep["skipped"]} == {
        "sub001__LH_Par_L_DtP",
        "sub001__RH_Per_C_PtD",
        "sub002__RH_Per_C_PtD",
    }
    assert rep["problems"] == [
        f"{root / 'calib_matrix.csv'}: C is not rigid" + rep["problems"][0].split("C is not rigid")[1]
    ]
