"""The learnability stage on tiny hand-made data: the audit's numbers, the ridge probe, the
pass criterion (it passes where the motion is visible in the frames and fails where it is not),
the decorrelation curve, and one-line errors naming the file."""

from __future__ import annotations

import h5py
import numpy as np
import pandas as pd
import pytest
from scipy.ndimage import gaussian_filter

from ultrasodm.core import geometry
from ultrasodm.core.errors import DataError
from ultrasodm.data.preprocess import write_cache
from ultrasodm.learnability.features import (
    BASE_NAMES,
    SIGNED,
    causal_mean,
    feature_names,
    probe_features,
    window_mean,
)
from ultrasodm.learnability.probe import fit_ridge, r2_score
from ultrasodm.learnability.stage import COLUMNS, fit_probe, label_audit, load_scans, run_learnability
from ultrasodm.priors.flow import flow_estimator, scan_flow

C = np.array([[0.23, -0.22, 0.95, -70.7], [-0.19, -0.97, -0.18, -80.7], [0.95, -0.14, -0.26, -46.2], [0, 0, 0, 1.0]])
C[:3, :3] = np.linalg.qr(C[:3, :3])[0]  # an exact rotation
H, W = 40, 48
S = np.diag([1.0, 1.0, 1.0, 1.0])  # 1 mm pixels: flow in px = motion in mm
NAMES = ("LH_Par_L_DtP", "RH_Par_L_PtD", "LH_Per_C_DtP", "RH_Per_C_PtD")


def _tforms(local_params: np.ndarray) -> np.ndarray:
    glob = geometry.chain_local(geometry.params_to_matrix(local_params))
    return C @ glob @ np.linalg.inv(C)  # tforms[0] = C C^-1 = I: the label maths gives back glob


def _scans(rng, n_frames: int, visible: bool, tz: bool = False):
    """One scan per protocol: the probe slides sideways (+x for DtP, -x for PtD) by 0.6-1.0 px per
    frame; ``visible``: the frames are crops of one smooth texture moving with it; otherwise fresh
    texture every frame (the motion cannot be seen). ``tz``: the motion is elevational instead."""
    for name in NAMES:
        sign = 1.0 if name.endswith("DtP") else -1.0
        speed = sign * rng.uniform(0.6, 1.0) * (1 + 0.3 * np.sin(np.arange(n_frames - 1) / 3.0))
        params = np.zeros((n_frames - 1, 6))
        params[:, 5 if tz else 3] = speed
        texture = gaussian_filter(rng.normal(size=(H + 8, W + 80)), 1.5)
        texture = np.clip(128 + 40 * texture / texture.std(), 1, 255)
        offsets = np.r_[0.0, np.cumsum(speed)] + 40.0
        frames = []
        for i, o in enumerate(offsets):
            if not visible:
                texture = np.clip(128 + 40 * gaussian_filter(rng.normal(size=texture.shape), 1.5) / 0.1, 1, 255)
            x0 = int(np.floor(o))
            f = o - x0  # sub-pixel shift by linear interpolation
            crop = (1 - f) * texture[4 : 4 + H, x0 : x0 + W] + f * texture[4 : 4 + H, x0 + 1 : x0 + 1 + W]
            frames.append(
                np.clip(np.round(crop), 1, 255).astype(np.uint8)
                if not tz
                else np.clip(np.round(texture[4 : 4 + H, 40 : 40 + W]), 1, 255).astype(np.uint8)
            )
        yield name, np.stack(frames), _tforms(params)


def _write_split(root, split: str, subjects, n_frames: int, visible: bool, seed: int, tz: bool = False):
    rng = np.random.default_rng(seed)
    items = []
    for sub in subjects:
        for name, frames, tforms in _scans(rng, n_frames, visible, tz):
            items.append(
                {
                    "key": f"sub{sub:03d}__{name}",
                    "subject": f"{sub:03d}",
                    "scan": name,
                    "frames": frames,
                    "tforms": tforms,
                }
            )
    cache = root / f"cache_{split}.h5"
    write_cache(cache, items, S_orig=S, C=C, orig_size=(H, W), image_size=(H, W), split=split)
    flow_path = root / f"flow_{split}.h5"
    estimate = flow_estimator("dis", "medium", 0)
    with h5py.File(flow_path, "w") as f:
        for item in items:
            f.create_dataset(f"scans/{item['key']}/flow", data=scan_flow(item["frames"], estimate))
    return cache, flow_path


def _run(root, visible: bool, tz: bool = False):
    fit = _write_split(root, "train", range(3), 30, visible, 1, tz)
    ev = _write_split(root, "val", range(3, 4), 30, visible, 2, tz)
    out = [root / "learnability.csv", root / "learnability.md", root / "learnability.png"]
    table = run_learnability(
        *fit, *ev, *out, {"ridge_alpha": 0.01, "decorrelation": {"max_lag": 3, "bin_mm": 1.0, "max_mm": 4.0}}
    )
    return table, out


def _value(table, section, group, dof, metric):
    sel = table[(table.section == section) & (table.group == group) & (table.dof == dof) & (table.metric == metric)]
    assert len(sel) == 1, (section, group, dof, metric)
    return float(sel.value.iloc[0])


def test_probe_passes_where_the_motion_is_visible(tmp_path):
    table, (csv, md, png) = _run(tmp_path, visible=True)
    assert list(pd.read_csv(csv).columns) == list(COLUMNS) and png.stat().st_size > 10_000
    for plane in ("Par", "Per"):
        ratio = _value(table, "criterion", plane, "probe/no_motion", "FD_ratio")
        assert ratio < 0.3, (plane, ratio)
        assert _value(table, "criterion", plane, "probe/no_motion", "pass") == 1.0
        assert _value(table, "probe", plane, "tx", "R2") > 0.8
        # Linear (the training mean, ~0 over balanced directions) does not beat standing still
        assert _value(table, "ceilings", plane, "linear", "FD") > 0.8 * _value(
            table, "ceilings", plane, "no_motion", "FD"
        )
        assert _value(table, "ceilings", plane, "scan_mean", "GPE_score") > 0.5
        np.testing.assert_allclose(_value(table, "ceilings", plane, "no_motion", "GPE_score"), 0.0, atol=1e-9)
        # in-plane parameters perfect: the whole motion here is tx, so the drift vanishes
        assert _value(table, "ceilings", plane, "in_plane_perfect", "FD") < 1e-6
    assert "PASS" in md.read_text() and "FAIL" not in md.read_text()


def test_probe_fails_where_the_frames_do_not_show_the_motion(tmp_path):
    table, (_, md, _) = _run(tmp_path, visible=False)
    for plane in ("Par", "Per"):
        assert _value(table, "criterion", plane, "probe/no_motion", "FD_ratio") > 0.5
        assert _value(table, "criterion", plane, "probe/no_motion", "pass") == 0.0
    assert "FAIL" in md.read_text()


def test_same_data_gives_the_same_table(tmp_path):
    a, _ = _run(tmp_path / "a", visible=True)
    b, _ = _run(tmp_path / "b", visible=True)
    pd.testing.assert_frame_equal(a, b)


def test_decorrelation_curve_against_elevational_displacement(tmp_path):
    # frames that never change while the labels move elevationally: no decorrelation at any distance
    static, _ = _run(tmp_path / "static", visible=True, tz=True)
    dec = static[static.section == "decorrelation"]
    assert len(dec) >= 2 and set(dec.group) == {"Par", "Per"}
    np.testing.assert_allclose(dec.value.to_numpy(), 0.0, atol=1e-9)
    # fresh texture every frame: fully decorrelated
    fresh, _ = _run(tmp_path / "fresh", visible=False)
    dec = fresh[fresh.section == "decorrelation"]
    assert len(dec) >= 1 and np.all(dec.value.to_numpy() > 0.8)


def test_label_audit_numbers():
    y = np.array([[0, 0, 0, 1.0, 0, 0], [0, 0, 0, 3.0, 0, 0]])
    scans = [
        {"plane": "Par", "direction": "DtP", "local_params": y},
        {"plane": "Par", "direction": "PtD", "local_params": -y},
    ]
    rows = pd.DataFrame(label_audit(scans))
    tx = rows[(rows.group == "Par") & (rows.dof == "tx")].set_index("metric")["value"]
    assert tx["global_mean"] == 0.0 and tx["mean_abs_scan_mean"] == 2.0 and tx["within_scan_sd"] == 1.0
    a1 = rows[(rows.group == "Par_DtP") & (rows.dof == "a1")].set_index("metric")["value"]
    assert a1["within_scan_sd"] == 0.0


def test_ridge_recovers_a_linear_map_in_closed_form():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(500, 4)) * [1.0, 10.0, 0.1, 1.0]
    X[:, 3] = 2.0  # a constant column gets no weight
    W = np.array([[1.0, -2.0], [0.5, 0.0], [10.0, 3.0], [0.0, 0.0]])
    Y = X @ W + 0.01 * rng.normal(size=(500, 2))
    ridge = fit_ridge(X, Y, 1e-8)
    np.testing.assert_allclose(ridge.predict(X), Y, atol=0.05)
    assert np.all(r2_score(Y, ridge.predict(X)) > 0.999)
    heavy = fit_ridge(X, Y, 1e3)  # a large penalty shrinks towards the mean
    np.testing.assert_allclose(heavy.predict(X), np.broadcast_to(Y.mean(axis=0), Y.shape), atol=0.05)
    with pytest.raises(ValueError, match="alpha"):
        fit_ridge(X, Y, 0.0)


def test_missing_flow_names_the_file(tmp_path):
    cache, flow = _write_split(tmp_path, "train", range(1), 20, True, 3)
    with h5py.File(flow, "a") as f:
        del f[f"scans/sub000__{NAMES[0]}"]
    with pytest.raises(DataError, match=str(flow)):
        load_scans(cache, flow)
    with pytest.raises(DataError, match="nothere"):
        load_scans(cache, tmp_path / "nothere.h5")


def test_compare_split_reports_the_same_ceilings_on_a_second_split(tmp_path):
    fit = _write_split(tmp_path, "train", range(3), 30, True, 1)
    ev = _write_split(tmp_path, "val", range(3, 4), 30, True, 2)
    cmp = _write_split(tmp_path, "test", range(4, 5), 30, True, 3)
    out = [tmp_path / "learnability.csv", tmp_path / "learnability.md", tmp_path / "learnability.png"]
    cfg = {"ridge_alpha": 0.01, "compare_split": "test", "decorrelation": {"max_lag": 3, "bin_mm": 1.0, "max_mm": 4.0}}
    table = run_learnability(*fit, *ev, *out, cfg, compare_cache=cmp[0], compare_flow=cmp[1])
    # the val rows are those of a run without the second split; the test rows are their own numbers
    alone, _ = _run(tmp_path / "alone", visible=True)
    pd.testing.assert_frame_equal(table[table.section != "compare"].reset_index(drop=True), alone)
    compare = table[table.section == "compare"]
    assert set(compare.dof) == {
        "no_motion",
        "linear",
        "scan_mean",
        "in_plane_perfect",
        "smoothed_gt",
        "probe_window",
        "probe_network",
        "probe",
    }
    for plane in ("Par", "Per"):
        probe = _value(table, "compare", plane, "probe", "FD")
        assert probe < 0.3 * _value(table, "compare", plane, "no_motion", "FD")
        assert probe != _value(table, "ceilings", plane, "probe", "FD")  # another split, other scans
    assert "ceilings on the test split" in out[1].read_text()


def test_direction_context_adds_the_slow_signed_cues():
    base = np.random.default_rng(0).normal(size=(40, len(BASE_NAMES)))
    short = probe_features(base, 2)
    assert short.shape[1] == len(feature_names(2))
    np.testing.assert_array_equal(probe_features(base, 2, 2), short)  # no longer than context: nothing added
    full = probe_features(base, 2, 10)
    names = feature_names(2, 10)
    assert full.shape == (40, len(names)) and full.shape[1] == short.shape[1] + 2 * len(SIGNED)
    np.testing.assert_array_equal(full[:, : short.shape[1]], short)
    slow = [names.index(f"slow_{BASE_NAMES[i]}") for i in SIGNED]
    np.testing.assert_allclose(full[:, slow], window_mean(base, 10)[:, SIGNED])


def test_causal_direction_context_reads_only_the_past():
    """The probe_network row's slow cues: the mean of the context pairs ending at each pair (the
    networks' flow context), so changing a later pair changes no earlier row."""
    base = np.random.default_rng(2).normal(size=(40, len(BASE_NAMES)))
    mean = causal_mean(base, 5)
    np.testing.assert_allclose(mean[10], base[6:11].mean(axis=0))
    np.testing.assert_allclose(mean[2], base[:3].mean(axis=0))  # fewer at the start of the scan
    names = feature_names(2, 5)
    slow = [names.index(f"slow_{BASE_NAMES[i]}") for i in SIGNED]
    causal = probe_features(base, 2, 5, causal=True)
    np.testing.assert_allclose(causal[:, slow], mean[:, SIGNED])
    assert not np.allclose(causal[:, slow], probe_features(base, 2, 5)[:, slow])  # not the centred mean
    later = base.copy()
    later[30:] += 1.0
    np.testing.assert_array_equal(causal_mean(later, 5)[:30], mean[:30])


def test_per_plane_probe_fits_each_plane_its_own_map():
    """Par and Per with opposite maps from the same features: a pooled probe averages them away,
    the per-plane probe recovers each; a scan of another plane gets the pooled map."""
    rng = np.random.default_rng(1)
    A = rng.normal(size=(len(BASE_NAMES), 6))

    def scan(plane, sign):
        base = rng.normal(size=(60, len(BASE_NAMES)))
        return {"plane": plane, "base": base, "local_params": sign * base @ A}

    train = [scan("Par", 1.0), scan("Per", -1.0), scan("Par", 1.0), scan("Per", -1.0)]
    test_par, test_per, other = scan("Par", 1.0), scan("Per", -1.0), scan("other", 1.0)
    per_plane = fit_probe(train, 1e-6, 0, per_plane=True)
    pooled = fit_probe(train, 1e-6, 0)
    assert set(per_plane.ridges) == {"all", "Par", "Per"} and set(pooled.ridges) == {"all"}
    for s in (test_par, test_per):
        np.testing.assert_allclose(per_plane.predict(s), s["local_params"], atol=1e-3)
        assert np.abs(pooled.predict(s) - s["local_params"]).mean() > 0.5 * np.abs(s["local_params"]).mean()
    np.testing.assert_array_equal(per_plane.predict(other), pooled.predict(other))
