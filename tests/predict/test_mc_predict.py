"""MC-dropout prediction of whole scans through the inference module's sliding window."""

import h5py
import numpy as np
import pytest
import torch

from testkit.config import tiny_config
from testkit.models import write_tiny_split
from ultrasodm.core.geometry import chain_local, params_to_matrix
from ultrasodm.models import build_model, model_record, variant_spec
from ultrasodm.predict.mc import mc_predict_split, read_uncertainty_predictions
from ultrasodm.training.data import SplitFiles, load_split, scan_window
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mc")
    cfg = tiny_config()
    paths = write_tiny_split(tmp, "test", n_scans=2, n_frames=4, embedding_dim=3)
    torch.manual_seed(0)
    model = build_model("ultrasodm", cfg, embedding_dim=3)
    torch.nn.init.normal_(model.regressor.net[-1].weight, std=0.5)  # the untrained head is all zero
    path = tmp / "model.pt"
    torch.save(model_record(model, variant_spec(cfg, "ultrasodm"), 3, window=4), path)
    files = SplitFiles(paths["cache"], paths["flow"], paths["embedding"], paths["group"])
    return model.eval(), path, files.for_spec(variant_spec(cfg, "ultrasodm")), tmp


def test_whole_scan_moments_match_the_window_and_are_seeded(setup):
    model, path, files, tmp = setup
    summary = mc_predict_split(path, files, tmp / "a.h5", k=6, seed=3, window=4, batch_size=2)
    mc_predict_split(path, files, tmp / "b.h5", k=6, seed=3, window=4, batch_size=2)
    assert summary["scans"] == 2 and summary["k"] == 6
    a, b = read_uncertainty_predictions(tmp / "a.h5"), read_uncertainty_predictions(tmp / "b.h5")
    data = load_split(files)
    for scan in data.scans:
        pa = a[scan.key]
        np.testing.assert_array_equal(pa["sigma2"], b[scan.key]["sigma2"])
        assert pa["sigma2"].shape == (4,) and pa["sigma2"][0] == 0.0 and (pa["sigma2"][1:] > 0).all()
        # a 4-frame scan is one window of 4 frames: the file holds that window's mu and sigma^2
        batch = torch.utils.data.default_collate([scan_window(scan, 0, 4, data.has)])
        batch = {k: v for k, v in batch.items() if k not in ("local", "local_params")}
        mu, sigma2 = mc_dropout_predict(model, batch, 6, 3)
        np.testing.assert_allclose(pa["sigma2"][1:], sigma2[0].numpy(), rtol=1e-5)
        np.testing.assert_allclose(pa["global_pred"], chain_local(params_to_matrix(mu[0].double().numpy())), atol=1e-5)
    with h5py.File(tmp / "a.h5") as f:
        assert f.attrs["mc_samples"] == 6 and f.attrs["mc_seed"] == 3


def test_whole_scan_window_is_accepted_as_in_predict_scans(setup):
    # a 4-frame scan predicted as one whole-scan window is the 4-frame window's prediction
    _, path, files, tmp = setup
    summary = mc_predict_split(path, files, tmp / "scan.h5", k=4, seed=1, window="scan", batch_size=2)
    mc_predict_split(path, files, tmp / "four.h5", k=4, seed=1, window=4, batch_size=2)
    assert summary["window"] == "scan"
    whole, four = read_uncertainty_predictions(tmp / "scan.h5"), read_uncertainty_predictions(tmp / "four.h5")
    for key, pred in four.items():
        np.testing.assert_allclose(whole[key]["sigma2"], pred["sigma2"], rtol=1e-6)
        np.testing.assert_allclose(whole[key]["global_pred"], pred["global_pred"], atol=1e-6)


def test_heteroscedastic_variant_writes_its_aleatoric_variance(tmp_path):
    variants = {"het": {"components": {"encoder": "cnn", "tokens": "pool"}, "heteroscedastic": True}}
    cfg = tiny_config(variants=variants)
    paths = write_tiny_split(tmp_path, "test", n_scans=1, n_frames=5, embedding_dim=3)
    torch.manual_seed(0)
    spec = variant_spec(cfg, "het")
    model = build_model("het", cfg)
    torch.nn.init.normal_(model.regressor.net[-1].weight, std=0.5)
    torch.save(model_record(model, spec, None, window=5), tmp_path / "model.pt")
    files = SplitFiles(paths["cache"])
    mc_predict_split(tmp_path / "model.pt", files, tmp_path / "p.h5", k=3, seed=0, window=5)
    p = next(iter(read_uncertainty_predictions(tmp_path / "p.h5").values()))
    data = load_split(files)
    batch = torch.utils.data.default_collate([scan_window(data.scans[0], 0, 5, data.has)])
    with torch.no_grad():
        out = model.eval()({"frames": batch["frames"]})
    expected = (model.scaling.scale**2 * torch.exp(out["log_var"])).sum(-1)[0].numpy()
    assert p["aleatoric"][0] == 0.0
    np.testing.assert_allclose(p["aleatoric"][1:], expected, rtol=1e-5)
