"""ultrasodm.data.io: calibration CSV, scan and landmark files, both folder layouts."""

import h5py
import numpy as np
import pytest

from testkit.tinydata import C_TUSREC, S_FULL, SCANS, make_tiny_dataset
from ultrasodm.core.errors import DataError
from ultrasodm.data import io

SPEC_CSV = """scaling_from_pixel_to_mm
0.229389190673828,0,0,0
0,0.220979690551758,0,0
0,0,1,0
0,0,0,1
spatial_calibration_from_image_coordinate_system_to_tracking_tool_coordinate_system
0.231064671309448,-0.21805203504134,0.948189025293473,-70.7413291931152
-0.190847036221471,-0.965787272832032,-0.175591436013112,-80.6505661010742
0.954036962825936,-0.140386087807861,-0.264773903381482,-46.1766223907471
0,0,0,1
"""


def test_read_calib_spec_values(tmp_path):
    path = tmp_path / "calib_matrix.csv"
    path.write_text(SPEC_CSV)
    S, C = io.read_calib(path)
    assert S.dtype == np.float64 and C.shape == (4, 4)
    np.testing.assert_array_equal(S, S_FULL)
    np.testing.assert_array_equal(C, C_TUSREC)


def test_write_calib_exact_format_and_round_trip(tmp_path):
    path = tmp_path / "calib_matrix.csv"
    io.write_calib(path, S_FULL, C_TUSREC)
    assert path.read_text() == SPEC_CSV  # byte for byte the published layout
    S, C = io.read_calib(path)
    np.testing.assert_array_equal(S, S_FULL)
    np.testing.assert_array_equal(C, C_TUSREC)


@pytest.mark.parametrize(
    "text, message",
    [
        ("\n".join(SPEC_CSV.splitlines()[:9]) + "\n", "must have 10 lines"),
        (SPEC_CSV.replace("0,0.220979690551758,0,0", "0,abc,0,0"), "line 3"),
        (SPEC_CSV.replace("0,0,0,1\nspatial", "0,0,1\nspatial"), "line 5"),
        (SPEC_CSV.replace("scaling_from_pixel_to_mm", "1,2,3,4"), "line 1 must be a header"),
    ],
)
def test_bad_calib_is_one_line_naming_the_file(tmp_path, text, message):
    path = tmp_path / "calib_matrix.csv"
    path.write_text(text)
    with pytest.raises(DataError) as exc:
        io.read_calib(path)
    assert str(exc.value).startswith(f"{path}: ") and message in str(exc.value) and "\n" not in str(exc.value)


def test_scan_round_trip_and_determinism(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (6, 8, 10), dtype=np.uint8)
    tforms = rng.normal(size=(6, 4, 4))
    events = np.arange(6, dtype=np.uint8) % 6
    io.write_scan(tmp_path / "a.h5", frames, tforms, {"sim_events": events})
    io.write_scan(tmp_path / "b.h5", frames, tforms, {"sim_events": events})
    assert (tmp_path / "a.h5").read_bytes() == (tmp_path / "b.h5").read_bytes()
    f, t = io.read_scan(tmp_path / "a.h5")
    assert f.dtype == np.uint8 and t.dtype == np.float64
    np.testing.assert_array_equal(f, frames)
    np.testing.assert_array_equal(t, tforms)
    np.testing.assert_array_equal(io.read_events(tmp_path / "a.h5"), events)
    with h5py.File(tmp_path / "a.h5") as h:
        assert h["frames"].chunks == (1, 8, 10) and h["frames"].compression is None
    io.write_scan(tmp_path / "c.h5", frames, tforms)
    assert io.read_events(tmp_path / "c.h5") is None


def test_read_scan_errors_name_file_and_problem(tmp_path):
    path = tmp_path / "x.h5"
    io.write_scan(path, np.zeros((3, 4, 5), np.uint8), None)
    with pytest.raises(DataError, match=r"x\.h5: missing dataset 'tforms'"):
        io.read_scan(path)
    other = tmp_path / "t.h5"
    io.write_scan(other, None, np.tile(np.eye(4), (2, 1, 1)))
    with pytest.raises(DataError, match=r"t\.h5: 'tforms' has 2 rows, 'frames' has 3"):
        io.read_scan(path, other)
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5")
    with pytest.raises(DataError, match=r"junk\.h5: cannot open as HDF5"):
        io.read_scan(junk)
    with pytest.raises(DataError, match="file not found"):
        io.read_scan(tmp_path / "absent.h5")


def test_landmarks_round_trip(tmp_path):
    mapping = {"RH_Per_C_PtD": np.array([[1, 2, 3], [4, 5, 6]]), "LH_Par_L_DtP": np.array([[7, 8, 9]], np.int32)}
    io.write_landmarks(tmp_path / "landmark_000.h5", mapping)
    back = io.read_landmarks(tmp_path / "landmark_000.h5")
    assert list(back) == ["LH_Par_L_DtP", "RH_Per_C_PtD"]
    assert all(v.dtype == np.int64 for v in back.values())
    np.testing.assert_array_equal(back["RH_Per_C_PtD"], mapping["RH_Per_C_PtD"])


def test_list_scans_training_layout(tmp_path):
    root = make_tiny_dataset(tmp_path / "d", n_subjects=3)
    refs = io.list_scans(root)
    assert [r.key for r in refs] == [f"sub{s:03d}__{scan}" for s in range(3) for scan in sorted(SCANS)]
    assert refs[0].subject == "000" and refs[0].frames_path == refs[0].tforms_path
    assert refs[0].landmarks_path == root / "landmarks" / "landmark_000.h5"
    scan = io.load_scan(refs[1])
    assert scan.frames.shape == (20, 24, 32) and scan.tforms.shape == (20, 4, 4)
    assert scan.landmarks.shape == (4, 3) and scan.events.shape == (20,)


def test_list_scans_eval_layout_and_missing_file(tmp_path):
    root = make_tiny_dataset(tmp_path / "v", n_subjects=2, layout="eval", first_subject=50)
    refs = io.list_scans(root)
    assert refs[0].key == "sub050__LH_Par_L_DtP" and len(refs) == 4
    assert refs[0].frames_path.parent.parent.name == "frames" and refs[0].tforms_path.parent.parent.name == "transfs"
    assert refs[0].landmarks_path.parent.name == "landmark"
    scan = io.load_scan(refs[0])
    assert scan.events is None and scan.landmarks is not None
    gone = root / "transfs" / "051" / "RH_Per_C_PtD.h5"
    gone.unlink()
    with pytest.raises(DataError, match=r"transfs/051/RH_Per_C_PtD\.h5: file not found"):
        io.list_scans(root)


def test_unknown_layout(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="neither frames_transfs"):
        io.list_scans(tmp_path / "empty")
    with pytest.raises(DataError, match="dataset root not found"):
        io.list_scans(tmp_path / "nowhere")
