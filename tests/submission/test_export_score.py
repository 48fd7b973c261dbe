"""Export of the four TUS-REC DDFs and scoring from the exported arrays (ultrasodm.submission.export, .score)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from testkit.tinydata import H, W, make_tiny_dataset, tiny_S
from ultrasodm.cli import main as cli_main
from ultrasodm.core import geometry
from ultrasodm.core.errors import DataError
from ultrasodm.data import io
from ultrasodm.metrics import tusrec_metrics
from ultrasodm.submission.export import export_path, open_export, write_scan_ddfs
from ultrasodm.submission.score import SCORE_COLUMNS, score_dir, score_export


def _noisy_prediction(T_gt: np.ndarray, seed: int) -> np.ndarray:
    """A plausible wrong prediction: ground-truth local steps with 6-DoF noise, chained."""
    rng = np.random.default_rng(seed)
    local = geometry.global_to_local(T_gt)
    noise = geometry.params_to_matrix(
        np.column_stack([rng.normal(0, 0.01, (len(local), 3)), rng.normal(0, 0.2, (len(local), 3))])
    )
    return geometry.chain_local(local @ noise)


def _tiny_case(n=9, h=5, w=7, seed=3):
    rng = np.random.default_rng(seed)
    steps = np.column_stack([rng.normal(0, 0.05, (n - 1, 3)), rng.normal([0, 0, 0.5], 0.2, (n - 1, 3))])
    T_gt = geometry.chain_local(geometry.params_to_matrix(steps))
    S = np.diag([0.3, 0.25, 1.0, 1.0])
    landmarks = np.array([[1, 1, 1], [4, w, h], [n - 1, 3, 2], [2, 5, 4]])
    return T_gt, _noisy_prediction(T_gt, seed + 1), S, (h, w), landmarks


def test_export_matches_the_ddf_definition_by_hand(tmp_path):
    """GP/LP/GL/LL against D = T S p - S p written out per pixel, 1-based, row by row, frame 0 skipped."""
    T_gt, T_pred, S, (h, w), lm = _tiny_case()
    path = write_scan_ddfs(tmp_path / "a.h5", T_pred, S, (h, w), lm, key="sub000__x", chunk_frames=3)
    local = geometry.global_to_local(T_pred)
    with h5py.File(path, "r") as f:
        GP, LP, GL, LL = (f[k][()] for k in ("GP", "LP", "GL", "LL"))
        assert f.attrs["n_frames"] == len(T_pred) and tuple(f.attrs["image_size"]) == (h, w)
    assert GP.dtype == np.float32 and GP.shape == (len(T_pred) - 1, 3, h * w)
    assert GL.shape == LL.shape == (3, len(lm))
    for i in (1, 5, len(T_pred) - 1):
        for y in (1, h):
            for x in (1, 3, w):
                p = S @ np.array([x, y, 0.0, 1.0])
                col = (y - 1) * w + (x - 1)  # y slow, x fast
                np.testing.assert_allclose(GP[i - 1, :, col], (T_pred[i] @ p - p)[:3], rtol=1e-5, atol=1e-5)
                np.testing.assert_allclose(LP[i - 1, :, col], (local[i - 1] @ p - p)[:3], rtol=1e-5, atol=1e-5)
    for j, (f_, x, y) in enumerate(lm):
        p = S @ np.array([x, y, 0.0, 1.0])
        np.testing.assert_allclose(GL[:, j], (T_pred[f_] @ p - p)[:3], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(LL[:, j], (local[f_ - 1] @ p - p)[:3], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("chunk", [1, 2, 7, 100])
def test_chunked_export_equals_unchunked(tmp_path, chunk):
    T_gt, T_pred, S, size, lm = _tiny_case(n=12)
    whole = write_scan_ddfs(tmp_path / "whole.h5", T_pred, S, size, lm, chunk_frames=10_000)
    part = write_scan_ddfs(tmp_path / f"c{chunk}.h5", T_pred, S, size, lm, chunk_frames=chunk)
    with h5py.File(whole, "r") as a, h5py.File(part, "r") as b:
        for name in ("GP", "GL", "LP", "LL"):
            np.testing.assert_array_equal(a[name][()], b[name][()])


def test_compressed_export_holds_the_same_arrays(tmp_path):
    T_gt, T_pred, S, size, lm = _tiny_case()
    plain = write_scan_ddfs(tmp_path / "p.h5", T_pred, S, size, lm)
    packed = write_scan_ddfs(tmp_path / "z.h5", T_pred, S, size, lm, compression="gzip")
    with h5py.File(plain, "r") as a, h5py.File(packed, "r") as b:
        assert b["GP"].compression == "gzip"
        np.testing.assert_array_equal(a["GP"][()], b["GP"][()])


def test_score_of_export_equals_tusrec_metrics_from_transforms(tmp_path):
    T_gt, T_pred, S, size, lm = _tiny_case(n=15)
    path = write_scan_ddfs(tmp_path / "a.h5", T_pred, S, size, lm, chunk_frames=4)
    scored = score_export(path, T_gt, S, size, lm, chunk_frames=3)
    direct = tusrec_metrics(T_gt, T_pred, S, size, lm)
    assert set(scored) == set(direct)
    for k in direct:
        assert scored[k] == pytest.approx(direct[k], rel=1e-5, abs=1e-7), k
    assert scored["GPE"] > 0.1  # a real error, so the comparison above can fail


def test_exact_prediction_scores_one_and_identity_scores_zero(tmp_path):
    T_gt, _, S, size, lm = _tiny_case()
    exact = score_export(write_scan_ddfs(tmp_path / "e.h5", T_gt, S, size, lm), T_gt, S, size, lm)
    assert exact["GPE"] < 1e-4 and exact["final_score"] == pytest.approx(1.0, abs=1e-4)
    still = np.broadcast_to(np.eye(4), T_gt.shape)
    none = score_export(write_scan_ddfs(tmp_path / "i.h5", still, S, size, lm), T_gt, S, size, lm)
    assert none["final_score"] == pytest.approx(0.0, abs=1e-6)


def test_export_of_wrong_size_is_refused(tmp_path):
    T_gt, T_pred, S, (h, w), lm = _tiny_case()
    path = write_scan_ddfs(tmp_path / "a.h5", T_pred[:-1], S, (h, w), lm[lm[:, 0] < len(T_pred) - 2])
    with pytest.raises(DataError, match="a.h5: 'GP' is"):
        score_export(path, T_gt, S, (h, w), lm)
    with h5py.File(tmp_path / "broken.h5", "w") as f:
        f.create_dataset("GP", data=np.zeros((2, 3, 4), np.float32))
    with pytest.raises(DataError, match="broken.h5: missing dataset"):
        open_export(tmp_path / "broken.h5")


def test_score_command_on_the_validation_test_layout(tmp_path, capsys):
    """``ultrasodm score`` reads the eval layout (frames/, transfs/, landmark/, dataset_keys.h5)
    and agrees with tusrec_metrics computed from the scans' transforms."""
    root = make_tiny_dataset(tmp_path / "val", n_subjects=2, n_frames=10, seed=5, layout="eval", first_subject=50)
    assert (root / "dataset_keys.h5").exists() and not (root / "frames_transfs").exists()
    S, C = io.read_calib(root / "calib_matrix.csv")
    np.testing.assert_allclose(S, tiny_S())
    out = tmp_path / "export"
    expected = {}
    refs = io.list_scans(root)
    assert [r.key for r in refs][0] == "sub050__LH_Par_L_DtP"
    for k, ref in enumerate(refs[:3]):  # one scan left unexported on purpose
        scan = io.load_scan(ref)
        T_gt = geometry.global_transforms(scan.tforms, C)
        T_pred = _noisy_prediction(T_gt, k)
        write_scan_ddfs(export_path(out, ref.key), T_pred, S, (H, W), scan.landmarks, key=ref.key)
        expected[ref.key] = tusrec_metrics(T_gt, T_pred, S, (H, W), scan.landmarks)
    table, missing = score_dir(out, root)
    assert missing == [refs[3].key]
    assert list(table["key"]) == sorted(expected)
    for _, row in table.iterrows():
        for col in SCORE_COLUMNS:
            assert row[col] == pytest.approx(expected[row["key"]][col], rel=1e-5)
    assert cli_main(["score", "--pred", str(out), "--data", str(root)]) == 0
    printed = capsys.readouterr()
    assert "sub050__LH_Par_L_DtP" in printed.out and "mean" in printed.out
    assert "1 scan(s)" in printed.err
    assert (out / "scores.csv").exists() and (out / "scores.json").exists()


def test_score_command_names_an_export_of_an_unknown_scan(tmp_path, capsys):
    root = make_tiny_dataset(tmp_path / "d", n_subjects=1, n_frames=8, seed=1)
    T = np.broadcast_to(np.eye(4), (8, 4, 4))
    write_scan_ddfs(tmp_path / "ex" / "sub099__nope.h5", T, tiny_S(), (H, W))
    assert cli_main(["score", "--pred", str(tmp_path / "ex"), "--data", str(root)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sub099__nope.h5: scan 'sub099__nope' is not in" in err
