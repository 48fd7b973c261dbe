"""One trained model applied to one scan's raw frames: the object that turns frames into a
trajectory, its uncertainty, gate levels and trajectory intervals (``ScanPredictor``), with the
checkpoint loading and the settings it runs with. The pipeline's apply stage and ``ultrasodm
predict`` (``ultrasodm.submission.apply``), the closed-loop reacquisition (``ultrasodm.hitl``) and
the benchmarks use it; what it does per scan is in ``ultrasodm.submission.apply``'s docstring."""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd
import torch
from torch import nn

from ultrasodm.core.errors import ConfigError, DataError
from ultrasodm.core.utils import resolve_device
from ultrasodm.core.windows import parse_window, window_length
from ultrasodm.data.preprocess import model_scaling, resize_frames
from ultrasodm.models.registry import build_from_spec, load_model
from ultrasodm.models.variants import needs_flow, needs_priors
from ultrasodm.predict.window import average_over_windows, iter_window_batches, params_to_global, window_starts
from ultrasodm.priors.contrastive import embed_frames, load_encoder
from ultrasodm.priors.flow import flow_estimator, scan_flow
from ultrasodm.priors.grouping import GROUPING_DEFAULTS, dbscan_groups
from ultrasodm.training.data import Scan, flow_context_pairs, scan_positions
from ultrasodm.uncertainty.acquisition_model import frame_scores, load_classifier
from ultrasodm.uncertainty.conformal import INTERVAL_METRICS, frame_error_scale, scan_scales
from ultrasodm.uncertainty.diagnostics import relative_features
from ultrasodm.uncertainty.error_model import feature_matrix, load_error_model
from ultrasodm.uncertainty.gate import gate_levels, load_thresholds
from ultrasodm.uncertainty.mc_dropout import mc_dropout_predict, scan_sigma2

DEFAULT_WINDOW = 7  # when neither the caller nor the checkpoint names one (the curriculum's end)


# --------------------------------------------------------------------------- checkpoints
def first_state_mismatch(expected: Mapping[str, torch.Tensor], found: Mapping[str, torch.Tensor]) -> str | None:
    """The first key (in the model's own order) where saved weights do not fit the model, as a
    short phrase, or None when every key and shape agrees."""
    for key, tensor in expected.items():
        if key not in found:
            return f"'{key}' is missing from the checkpoint"
        if tuple(found[key].shape) != tuple(tensor.shape):
            return f"'{key}' has shape {list(found[key].shape)}, the config builds {list(tensor.shape)}"
    for key in found:
        if key not in expected:
            return f"'{key}' is in the checkpoint but not in the model the config builds"
    return None


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[nn.Module, dict]:
    """Rebuild a trained model from ``model.pt`` (``ultrasodm.models.load_model``: the stored
    variant spec builds the network, weights load strictly) on ``device``, in eval mode.

    A checkpoint whose weights do not fit its own config is refused with a one-line DataError
    naming the file and the first mismatching key, instead of torch's multi-line RuntimeError."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: checkpoint not found")
    try:
        model, record = load_model(path, map_location="cpu")
    except RuntimeError:
        # load_state_dict(strict=True) failed: rebuild to say where.
        record = torch.load(path, map_location="cpu", weights_only=True)
        expected = build_from_spec(record["spec"], record.get("embedding_dim")).state_dict()
        why = first_state_mismatch(expected, record["state_dict"]) or "weights do not load"
        raise DataError(
            f"{path}: weights do not match the config of variant '{record.get('variant', '?')}' stored with them: {why}"
        ) from None
    except KeyError as exc:
        raise DataError(f"{path}: checkpoint lacks {exc} (not a model.pt of train_model?)") from None
    except DataError as exc:  # torch's unpickling errors run over many lines: say it in one
        if "\n" not in str(exc):
            raise
        raise DataError(f"{path}: not a readable model.pt (torch.load with weights_only=True failed)") from None
    return model.to(device).eval(), record


# --------------------------------------------------------------------------- settings
@dataclass
class ApplySettings:
    """How to run a model on new scans. ``image_size`` (h, w) and ``window`` default to what the
    checkpoint records; ``flow`` / ``grouping`` are the config sections the pipeline used."""

    image_size: Sequence[int] | None = None
    window: int | str | None = None  # frames, or "scan" (one window over the whole scan)
    stride: int = 1
    batch_size: int = 16
    mc_samples: int = 0
    mc_seed: int = 0
    passes_per_call: int | None = None
    flow: Mapping[str, Any] = field(default_factory=dict)
    grouping: Mapping[str, Any] = field(default_factory=dict)
    encoder: str | os.PathLike | None = None  # contrastive encoder.pt (variants with priors)
    calibration: str | os.PathLike | None = None  # thresholds JSON (gate levels; of mc_dropout: needs mc_samples)
    acquisition: str | os.PathLike | None = None  # the acquisition classifier JSON (thresholds of that estimator)
    error_model: str | os.PathLike | None = None  # the label-free error model (thresholds of that estimator)
    intervals: str | os.PathLike | None = None  # conformal FD / DE intervals JSON (of the gate's estimator)


# the estimators whose score one model and its frames give here (the ensemble needs every seed)
APPLY_GATES = ("mc_dropout", "acquisition", "error_model")


def settings_from_config(cfg: Mapping[str, Any], *, mc: bool = False, **overrides) -> ApplySettings:
    """ApplySettings from a (validated) pipeline config: model resolution (preprocess.image_size),
    flow and grouping sections, the sliding window of the ``predict_scans`` rule
    (training.predict: window, stride, batch_size) and, with ``mc``, the
    MC-dropout settings of ``uncertainty`` (k, seed, passes_per_call). Keyword overrides that are
    not None win."""
    unc = cfg.get("uncertainty") or {}
    predict = (cfg.get("training") or {}).get("predict") or {}
    kw: dict[str, Any] = {
        "image_size": tuple((cfg.get("preprocess") or {}).get("image_size") or ()) or None,
        "flow": dict(cfg.get("flow") or {}),
        "grouping": dict(cfg.get("grouping") or {}),
    }
    # training.predict.window when the config sets one; else the checkpoint's own (the window its
    # variant predicts with: the curriculum's last length, or a long-context row's whole scan)
    if predict.get("window"):
        kw["window"] = parse_window(predict["window"])
    for name in ("stride", "batch_size"):
        if predict.get(name):
            kw[name] = int(predict[name])
    if mc:
        kw.update(
            mc_samples=int(unc.get("k", 10)),
            mc_seed=int(unc.get("seed", 0)),
            passes_per_call=unc.get("passes_per_call"),
        )
    kw.update({k: v for k, v in overrides.items() if v is not None})
    return ApplySettings(**kw)


# --------------------------------------------------------------------------- one scan
@dataclass
class ScanPrediction:
    global_pred: np.ndarray  # float64 (N, 4, 4) T_{0<-i}
    local_params: np.ndarray  # float64 (N-1, 6)
    sigma2: np.ndarray | None  # float64 (N,) with sigma_0^2 = 0, or None without MC-dropout
    level: np.ndarray | None  # int8 (N,) gate level, or None without thresholds
    gate_score: np.ndarray | None  # float64 (N,) the score the levels threshold (sigma2 for MC dropout)
    seconds: float
    intervals: dict | None = None  # {"FD_upper", "DE_upper", "FD_scale", "DE_scale"} with an intervals file


class ScanPredictor:
    """A loaded model plus everything its variant needs to turn raw frames into a trajectory."""

    def __init__(self, checkpoint: str | os.PathLike, settings: ApplySettings, device: str = "cpu"):

        self.device = resolve_device(device)
        self.checkpoint = Path(checkpoint)
        self.model, self.record = load_checkpoint(checkpoint, self.device)
        self.settings = settings
        spec = self.record["spec"]
        self.variant = str(self.record.get("variant", spec.get("name", "")))
        size = settings.image_size or self.record.get("image_size")
        if not size:
            raise ConfigError(
                f"{checkpoint}: the checkpoint does not record its image size; "
                "give the model resolution (--image-size H W or preprocess.image_size)"
            )
        self.image_size = (int(size[0]), int(size[1]))
        self.window = parse_window(settings.window or self.record.get("window") or DEFAULT_WINDOW)
        self.has = {"flow": needs_flow(spec), "embedding": needs_priors(spec), "group": needs_priors(spec)}
        self.has["flow_context"] = flow_context_pairs(spec)
        self.has["scan_positions"] = scan_positions(spec)
        if settings.mc_samples < 0:
            raise ConfigError(f"mc_samples must be >= 0, got {settings.mc_samples}")
        self.flow_fn = self._flow_estimator(settings.flow) if self.has["flow"] else None
        self.encoder = self._encoder(settings.encoder) if self.has["embedding"] else None
        self.thresholds = self.classifier = self.gate_estimator = self.error_model = self.intervals = None
        if settings.calibration is not None:
            self._load_gate(settings)
        if settings.intervals is not None:
            self._load_intervals(settings)

    def _load_gate(self, settings: ApplySettings) -> None:
        """The thresholds and what gives their score: MC dropout's K passes, or the acquisition
        classifier on the frame diagnostics (which need each pair's flow, also for a variant
        without flow). Thresholds of another estimator mean nothing on either score."""
        self.thresholds = load_thresholds(settings.calibration)
        self.gate_estimator = str(self.thresholds.details.get("estimator", "mc_dropout"))
        if self.gate_estimator not in APPLY_GATES:
            raise ConfigError(
                f"{settings.calibration}: thresholds of the '{self.gate_estimator}' estimator, which one model "
                "cannot give here: give the variant's thresholds_mc_dropout.json (or the acquisition estimator's)"
            )
        if self.gate_estimator == "mc_dropout" and settings.mc_samples < 1:
            raise ConfigError("gate levels need MC-dropout: give mc_samples >= 1 with a calibration file")
        if self.gate_estimator == "acquisition":
            if settings.acquisition is None:
                raise ConfigError(
                    f"{settings.calibration}: thresholds of the 'acquisition' estimator: give its classifier "
                    "(--acquisition results/uncertainty/<variant>/acquisition.json)"
                )
            self.classifier = load_classifier(settings.acquisition)
            self.diagnostics_flow_fn = self.flow_fn or self._flow_estimator(settings.flow)
        if self.gate_estimator == "error_model":
            if settings.error_model is None:
                raise ConfigError(
                    f"{settings.calibration}: thresholds of the 'error_model' estimator: give its model "
                    "(--error-model results/uncertainty/<variant>/error_model.pkl)"
                )
            self.error_model = load_error_model(settings.error_model)
            self.diagnostics_flow_fn = self.flow_fn or self._flow_estimator(settings.flow)

    def _load_intervals(self, settings: ApplySettings) -> None:
        """The conformal q of FD and DE (``ultrasodm.uncertainty.conformal``), for the gate's score."""
        path = Path(settings.intervals)
        if self.thresholds is None:
            raise ConfigError(f"{path}: the trajectory intervals scale the gate's score: give its --calibration")
        if not path.exists():
            raise DataError(f"{path}: intervals file not found")
        self.intervals = json.loads(path.read_text())
        if self.intervals.get("estimator") != self.gate_estimator:
            raise ConfigError(
                f"{path}: intervals of the '{self.intervals.get('estimator')}' estimator, the gate's is '{self.gate_estimator}'"
            )

    @staticmethod
    def _flow_estimator(flow_cfg: Mapping[str, Any]):

        # The same keys and defaults as ultrasodm.priors.flow.precompute_flow.
        return flow_estimator(
            flow_cfg.get("method", "dis"), flow_cfg.get("dis_preset", "medium"), flow_cfg.get("dis_finest_scale", 0)
        )

    def _encoder(self, path):

        if path is None:
            raise ConfigError(
                f"variant '{self.variant}' uses contrastive embeddings: give the frame encoder "
                "(--encoder results/contrastive/encoder.pt)"
            )
        encoder, ckpt = load_encoder(path)
        if [int(v) for v in ckpt["image_size"]] != list(self.image_size):
            raise DataError(
                f"{path}: the encoder was trained on {ckpt['image_size']} px frames, "
                f"the model runs at {list(self.image_size)}"
            )
        if encoder.embedding_dim != self.record.get("embedding_dim"):
            raise DataError(
                f"{path}: embeddings of size {encoder.embedding_dim}, the model "
                f"{self.checkpoint} expects {self.record.get('embedding_dim')}"
            )
        return encoder

    # ------------------------------------------------------------------ inputs
    def model_inputs(self, frames: np.ndarray) -> dict[str, np.ndarray]:
        """Raw uint8 frames (N, H, W) -> the arrays of a training ``Scan`` at model resolution:
        frames (N, h, w) uint8 [+ flow (N-1, 2, h, w) float16, embedding (N, E), group (N,)]."""
        small = resize_frames(frames, self.image_size)  # (N, h, w) uint8, cv2.INTER_AREA
        arrays: dict[str, np.ndarray] = {"frames": small}
        if self.flow_fn is not None:
            arrays["flow"] = scan_flow(small, self.flow_fn)  # (N-1, 2, h, w) float16, as stored
        if self.encoder is not None:
            g = {**GROUPING_DEFAULTS, **dict(self.settings.grouping)}
            arrays["embedding"] = embed_frames(self.encoder, small)  # (N, E) float32
            arrays["group"] = dbscan_groups(arrays["embedding"], g["eps"], g["min_samples"])  # (N,)
        n = len(small)
        # scan_window always slices the targets; at inference they are unknown and unused.
        arrays["local"] = np.broadcast_to(np.eye(4, dtype=np.float32), (n - 1, 4, 4))
        arrays["local_params"] = np.broadcast_to(np.zeros(6, dtype=np.float32), (n - 1, 6))
        return arrays

    # ------------------------------------------------------------------ prediction
    @torch.no_grad()
    def predict(self, frames: np.ndarray, key: str = "scan", progress=None, pixel_mm=None) -> ScanPrediction:
        """Trajectory (and uncertainty) of one scan from its raw frames uint8 (N, H, W); ``pixel_mm``:
        the (x, y) size in mm of a model-resolution pixel, needed by the acquisition gate."""
        if frames.ndim != 3 or len(frames) < 2:
            raise DataError(f"{key}: need uint8 frames [N,H,W] with N >= 2, got {list(frames.shape)}")
        t0 = time.perf_counter()
        scan = Scan(key, len(frames), self.model_inputs(frames))
        s = self.settings
        starts_all, values = [], []
        for starts, batch in iter_window_batches(scan, self.has, self.window, s.stride, s.batch_size):
            batch = {k: v.to(self.device) for k, v in batch.items() if k not in ("local", "local_params")}
            if s.mc_samples > 0:
                mu, sigma2 = mc_dropout_predict(self.model, batch, s.mc_samples, s.mc_seed, s.passes_per_call)
                out = torch.cat([mu, sigma2.unsqueeze(-1)], dim=-1)  # (b, T-1, 7)
            else:
                out = self.model(batch)["params"]  # (b, T-1, 6)
            values.append(out.float().cpu().numpy())
            starts_all += starts
            if progress is not None:
                progress.update(len(starts))
        merged = average_over_windows(scan.n_frames - 1, starts_all, np.concatenate(values))  # (N-1, 6|7)
        params = merged[:, :6]
        sigma2 = scan_sigma2(merged[:, 6]) if s.mc_samples > 0 else None  # (N,), sigma_0^2 = 0
        score = level = None
        if self.thresholds is not None:
            if self.classifier is not None:
                score = self._failure_probability(scan, key, pixel_mm)
            elif self.error_model is not None:
                score = self._predicted_error(scan, key, pixel_mm, sigma2, params)
            else:
                score = sigma2
            level = gate_levels(score, self.thresholds.tau1, self.thresholds.tau2)
        intervals = None
        if self.intervals is not None:
            u = scan_scales(frame_error_scale(score[1:], self.gate_estimator))
            q = {m: self.intervals["metrics"][m]["q"] for m in INTERVAL_METRICS}
            intervals = {**{f"{m}_upper": q[m] * u[m] for m in INTERVAL_METRICS}, **{f"{m}_scale": u[m] for m in u}}
        return ScanPrediction(
            params_to_global(params), params, sigma2, level, score, time.perf_counter() - t0, intervals
        )

    def _predicted_error(self, scan, key: str, pixel_mm, sigma2, params) -> np.ndarray:
        """(N,) the error model's predicted local error of each frame (frame 0: 0) from the MC-dropout
        sigma^2 and motion of this prediction and the frames' diagnostics (``ultrasodm.uncertainty.
        error_model``; the diagnostics' history is the one the model was fitted with)."""
        frames, flow = self._diagnostics_inputs(scan, key, pixel_mm)
        history = int(self.error_model.fit.get("history", 30))
        diag = relative_features(frames, flow, history=history, pixel_mm=pixel_mm)
        n = len(frames)
        table = pd.DataFrame(
            {
                "key": key,
                "frame": np.arange(1, n),
                "mc_sigma2": sigma2[1:],
                **{f"mu_{i}": params[:, i] for i in range(6)},
                **{name: v[1:] for name, v in diag.items()},
            }
        )
        return np.r_[0.0, self.error_model.score(feature_matrix(table, self.error_model.windows))]

    def _failure_probability(self, scan, key: str, pixel_mm) -> np.ndarray:
        """(N,) the acquisition classifier's score of a scan's model-resolution frames (frame 0: 0),
        from the flow the model read (or, for a variant without flow, computed the same way)."""
        frames, flow = self._diagnostics_inputs(scan, key, pixel_mm)
        return frame_scores(self.classifier, frames, flow, pixel_mm, self.classifier.history)

    def _diagnostics_inputs(self, scan, key: str, pixel_mm) -> tuple[np.ndarray, np.ndarray]:
        """The model-resolution frames and the flow the frame diagnostics read: the flow the model
        read, or, for a variant without flow, computed the same way."""
        if pixel_mm is None:
            raise ConfigError(f"{key}: the {self.gate_estimator} gate needs the model-resolution pixel size (pixel_mm)")
        frames = scan.arrays["frames"]
        flow = scan.arrays.get("flow")
        return frames, scan_flow(frames, self.diagnostics_flow_fn) if flow is None else flow

    def n_windows(self, n_frames: int) -> int:

        return len(window_starts(n_frames, window_length(self.window, n_frames), self.settings.stride))


def model_pixel_mm(S: np.ndarray, orig_size: Sequence[int], image_size: Sequence[int]) -> tuple[float, float]:
    """(x, y) mm of a model-resolution pixel: the diagonal of the cache's S_model
    (``ultrasodm.data.preprocess.model_scaling``), what the frame diagnostics were fitted with."""
    S_model = model_scaling(S, orig_size, image_size)
    return float(S_model[0, 0]), float(S_model[1, 1])
