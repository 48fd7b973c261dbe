"""Streaming inference: one new frame in, its pose, sigma^2 and gate level out, at acquisition time.

The window predictor (``ultrasodm.predict.window`` / ``ultrasodm.submission.apply``) runs the whole network on
every window of T frames. A frame arriving live changes only ONE frame pair, so almost all of that
work is a repeat. :class:`StreamingPredictor` splits :class:`ultrasodm.models.PoseNet` in two:

per pair (computed once, when its second frame arrives, and cached for the T-1 windows that use it):
    - the pair encoder on (I_{t-1}, I_t) [+ flow channels], the flow encoder and the alpha blend;
    - the patch embedding's linear map Linear(Patch(f)) (without its positional encoding);
    - the contrastive motion prior W_e [e_{t-1}, e_t, e_t - e_{t-1}] + G(change_t);
    - the FPS and NPS token orderings (from the two frames' gradient scores);
per window (re-run on the cached pairs of the trailing window every frame; cheap):
    - PE(t, i, j) with t the position IN THE WINDOW, the Inner Mamba, the Dual Mamba over the
      FPS / NPS serialisations with its gate, the cross-attention fusion and the regressor.

Why the temporal part is re-run instead of carried as a recurrent state: the trained model
defines a window's output with the Inner and Dual Mamba starting from a zero state at the window's
first pair, time encoded relative to the window, and a cross-attention that lets every pair of the
window attend to every other (non-causal). A Mamba state carried from frame to frame over the whole
scan (``mambapy``'s ``step``, O(1) per frame; measured in ``ultrasodm.bench.scaling``) would
therefore compute a different function from the one that was trained and calibrated. Re-running
the window part costs O(T) per frame: constant in the scan length, and small next to the encoder.

Engines: the deterministic per-pair and per-window parts are two small modules (``_PairTrunk``,
``_WindowPart``) that the predictor builds once and hands to an engine (``ultrasodm.predict.engines``):
eager torch, TorchScript, or ONNX Runtime, which removes most of the per-operator overhead that
dominates this work on a CPU (docs/streaming_options.md). The dropout draws and the K regressor
passes stay in torch, so the samples are the window predictor's whichever engine runs.

MC-dropout: the network's ``nn.Dropout`` layers sit in the regressor and, with
``architecture.token_dropout``, on the tokens entering the temporal module
(``ultrasodm.uncertainty.mc_dropout.stochastic_part``); the cached per-pair part is deterministic either
way. With dropout in the regressor only, the K passes share the window's features and only the
regressor runs K times; with token dropout, the window's temporal part runs K times (one batch of
K) on the cached tokens. The dropout masks are drawn exactly as ``mc_dropout_samples`` draws them
for a batch of one window (same seed => same samples).

Two outputs per new frame t (frame 0 is the reference, nothing to predict):

- **immediate** (causal, zero delay): the local transform T_{t-1<-t} from the trailing window
  (frames t-T+1 .. t; fewer while the first T frames arrive), with its sigma^2 and gate level, and
  the causal trajectory T_{0<-t} chained from immediate estimates;
- **final**: the window predictor averages each pair over all windows covering it (stride 1); pair
  p is final once the window starting at p has been seen (T-2 frames later). These are, to float
  tolerance, what ``inference.predict_scan_params`` / ``predict.scan.ScanPredictor`` give with stride 1
  (and, for sigma^2, batch size 1: masks of a batch of windows are drawn together).

Inputs per frame are what the pipeline's caches hold at model resolution: the frame (uint8
(h, w)), the optical flow from the previous frame ((2, h, w) pixels; flow variants), and the
contrastive embedding and DBSCAN group of the frame (variants with priors). DBSCAN groups are a
property of the whole scan; a streaming caller passes the labels it has (the benchmark uses the
pipeline's).
"""

from __future__ import annotations

import contextlib
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
import torch
from torch import nn

from ultrasodm.core.errors import DataError
from ultrasodm.core.geometry import params_to_matrix
from ultrasodm.models.embedding import VideoPatchEmbedding
from ultrasodm.models.sampling import sample_orderings
from ultrasodm.predict.engines import ENGINES, engine_part
from ultrasodm.priors.flow import flow_context_mean
from ultrasodm.uncertainty.gate import gate_level
from ultrasodm.uncertainty.mc_dropout import predictive_moments, seeded_rng, stochastic_part


@dataclass
class PairResult:
    """One local transform T_{p<-p+1} (pair p = frames p, p+1)."""

    pair: int
    params: np.ndarray  # (6,) ZYX rad, mm (mu of the K passes, or the deterministic prediction)
    sigma2: float | None = None
    level: int | None = None


@dataclass
class FrameResult:
    """What one new frame t >= 1 yields."""

    frame: int
    immediate: PairResult  # pair t-1, from the trailing window
    pose: np.ndarray  # (4, 4) causal T_{0<-t} chained from the immediate estimates
    final: list[PairResult] = field(default_factory=list)  # pairs that became final with this frame
    seconds: float = 0.0  # wall time of this push


@dataclass
class _Pair:
    """Cached per-pair features (the expensive part). Shapes for a (H, W) token grid of width D."""

    tokens: torch.Tensor  # (H, W, D) Linear(Patch(f)), no positional encoding; (1, 1, D) pooled
    prior: torch.Tensor | None  # (D,)
    orders: dict[str, torch.Tensor] | None  # "fps"/"nps": (M,) token indices
    grid: tuple[int, int]


def _frame_tensor(frame: np.ndarray, device) -> torch.Tensor:
    # As the training windows: uint8 / 255 in float32 (training.data.scan_window).
    arr = np.asarray(frame)
    if arr.dtype == np.uint8:
        arr = arr.astype(np.float32) / 255.0
    return torch.as_tensor(np.asarray(arr, dtype=np.float32), device=device)


@contextlib.contextmanager
def _seeded(seed: int, device: torch.device):
    """hitl.uncertainty.seeded_rng, without its per-call cost on CPU: CPU ops (dropout included)
    draw from torch's default CPU generator only, so seeding and restoring that one generator
    gives the same draws as torch.manual_seed (0.002 ms instead of 0.5 ms a call)."""
    if device.type != "cpu":
        with seeded_rng(seed, device):
            yield
        return
    gen = torch.default_generator
    state = gen.get_state()
    gen.manual_seed(int(seed))
    try:
        yield
    finally:
        gen.set_state(state)


class _PairTrunk(nn.Module):
    """The per-pair part: pairs (1, 2 or 4, h, w) [, flow (1, 2, h, w)] -> Linear(Patch(f_fused))
    (1, D, H, W) for patch tokens, Linear(mean f_fused) (1, D) for pooled ones (no PE: that
    depends on the pair's place in the window)."""

    def __init__(self, model: nn.Module, patch_tokens: bool):
        super().__init__()
        self.model = model
        self.patch_tokens = patch_tokens

    def forward(self, pairs: torch.Tensor, *flow: torch.Tensor) -> torch.Tensor:
        f = self.model.fused_features(pairs, flow[0] if flow else None)
        return self.model.embed.linear(f if self.patch_tokens else f.mean(dim=(-2, -1)))


class _WindowPart(nn.Module):
    """The deterministic part of ``temporal_features`` after the token dropout: tokens (n, T', N, D)
    [, the orderings (n, T', M) of the model's streams, in order] -> features (n, T', D)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, tokens: torch.Tensor, *orders: torch.Tensor) -> torch.Tensor:
        streams = dict(zip(self.model.streams, orders)) or None
        return self.model.pair_features(self.model.temporal(tokens), streams)


class StreamingPredictor:
    """Per-frame predictor for a trained :class:`~ultrasodm.models.PoseNet` (see the module doc).

    ``window``: T frames, as the window predictor; ``k``: MC-dropout passes (0: deterministic);
    ``seed``: the MC seed (as ``uncertainty.seed``); ``thresholds``: a ``hitl.gate.Thresholds`` for
    gate levels (needs k >= 1). ``engine``: what runs the deterministic per-pair and per-window parts:
    ``torch`` (eager), ``torchscript`` or ``onnxruntime`` (``ultrasodm.predict.engines``, CPU; the
    fastest for these small graphs, docs/streaming_options.md) with ``threads`` intra-op threads
    (ONNX Runtime's; torch's are the process's); the dropout draws and the K regressor passes run
    in torch either way, so every engine gives the same samples.
    """

    def __init__(
        self,
        model: nn.Module,
        window: int,
        k: int = 0,
        seed: int = 0,
        passes_per_call: int | None = None,
        thresholds=None,
        engine: str = "torch",
        threads: int = 1,
    ):

        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        if not hasattr(model, "encoder") or not hasattr(model, "regressor"):
            raise ValueError(f"streaming needs a network (PoseNet), got {type(model).__name__}")
        if window < 2:
            raise ValueError(f"window must be >= 2 frames, got {window}")
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        if thresholds is not None and k < 1:
            raise ValueError("gate levels need MC-dropout: k >= 1 with thresholds")
        stochastic = stochastic_part(model)
        if k > 0 and stochastic is None:
            raise ValueError(
                "streaming MC-dropout needs every nn.Dropout in the model's token dropout or "
                "regressor (the per-pair features are cached and must not be stochastic)"
            )
        self.model = model.eval()
        self.stochastic_tokens = stochastic == "tokens"  # else only the regressor samples
        # MC mode = eval everywhere, these layers sampling. Toggling only them per window (instead
        # of hitl's mc_dropout_mode, which walks every module twice) saves ~10 ms a frame on CPU.
        self._dropouts = [mod for mod in model.modules() if isinstance(mod, nn.Dropout)]
        self.window = int(window)
        self.k = int(k)
        self.seed = int(seed)
        self.passes_per_call = passes_per_call
        self.thresholds = thresholds
        self.device = next(model.parameters()).device
        self.patch_tokens = isinstance(model.embed, VideoPatchEmbedding)
        self.uses_flow = model.flow_mode != "none"
        self.flow_context = int(getattr(model, "flow_context", 0))  # pairs of causal flow context
        self.uses_prior = hasattr(model, "prior")
        self.engine = engine
        self.threads = int(threads)
        self._flow_stream = model.flow_mode == "blend"  # the flow enters the trunk as its own stream
        if engine == "onnxruntime" and self.device.type != "cpu":
            raise ValueError(f"engine onnxruntime runs on CPU; the model is on {self.device}")
        # built once: the engine's graphs of the per-pair and the per-window part
        self._trunk = engine_part(engine, _PairTrunk(model, self.patch_tokens), threads)
        self._window_part = engine_part(engine, _WindowPart(model), threads)
        self.reset()

    def reset(self) -> None:
        """Forget the scan: the next frame pushed is frame 0."""
        self._pairs: deque[_Pair] = deque(maxlen=self.window - 1)
        self._recent_flows: deque[np.ndarray] = deque(maxlen=max(1, self.flow_context))  # the context's flows
        self._t = -1
        self._prev: dict | None = None  # previous frame's tensors
        self._shape = None
        self._pose = np.eye(4)
        self._sums: dict[int, np.ndarray] = {}  # pair -> [sum params (6), sum sigma2, count]
        self._last_growing: list[PairResult] | None = None  # outputs of the last window < T frames
        self._final_upto = -1  # pairs <= this are final
        self._full_seen = False

    # ------------------------------------------------------------------ per pair
    @torch.inference_mode()
    def _pair_features(self, prev: dict, cur: dict, flow: torch.Tensor | None) -> _Pair:
        m = self.model
        frames = torch.stack([prev["frame"], cur["frame"]])[None]  # (1, 2, h, w)
        flow = None if flow is None else flow[None]  # (1, 2, h, w)
        pairs = m.pair_input(frames, None if flow is None else flow[:, None])[:, 0]  # (1, 2 or 4, h, w)
        t = self._trunk(
            pairs, *((flow,) if self._flow_stream else ())
        )  # Linear(Patch(f_fused)): (1, D, H, W); pooled: (1, D)
        if self.patch_tokens:
            grid = tuple(t.shape[-2:])
            tokens = t[0].permute(1, 2, 0)  # (H, W, D)
        else:
            tokens = t[0][None, None, :]  # (1, 1, D)
            grid = (1, 1)
        prior = None
        if self.uses_prior:
            emb = torch.stack([prev["embedding"], cur["embedding"]])[None]  # (1, 2, E)
            grp = torch.stack([prev["group"], cur["group"]])[None]  # (1, 2)
            prior = m.prior(emb, grp)[0, 0]  # (D,)
        orders = None
        if m.streams:
            N = grid[0] * grid[1]
            s = m.sampling
            o = sample_orderings(frames, grid, min(s["tokens"], N), min(s["k"], N), s["tau_grad"])
            orders = {name: v[0, 0] for name, v in o.items()}  # (M,)
        return _Pair(tokens, prior, orders, grid)

    # ------------------------------------------------------------------ per window
    def _window_tokens(self, pairs: list[_Pair]) -> tuple[torch.Tensor, dict | None]:
        """The trunk's output for a window of cached pairs: tokens (1, T', N, D) with PE(t, i, j)
        (t counted in the window) and the prior, and the FPS / NPS orderings {(1, T', M)}."""
        m = self.model
        Tp = len(pairs)
        H, W = pairs[0].grid
        x = torch.stack([p.tokens for p in pairs])[None]  # (1, T', H, W, D)
        D = x.shape[-1]
        if self.patch_tokens:
            x = x + m.embed.pe(Tp, H, W, device=x.device).to(x.dtype)  # + PE(t, i, j)
        else:
            x = x + m.embed.pe(Tp, 1, 1, device=x.device)[:, 0, 0, :].to(x.dtype)[:, None, None, :]
        tokens = x.reshape(1, Tp, H * W, D)  # (1, T', N, D)
        if self.uses_prior:
            tokens = tokens + torch.stack([p.prior for p in pairs])[None, :, None, :]
        orders = None
        if m.streams:
            orders = {name: torch.stack([p.orders[name] for p in pairs])[None] for name in pairs[0].orders}
        return tokens, orders

    def _temporal_features(self, tokens: torch.Tensor, orders: dict | None) -> torch.Tensor:
        """= ``model.temporal_features``: the token dropout here (its draws come from torch's
        generator, as in the window predictor), the deterministic rest by the engine."""
        e = self.model.token_dropout(tokens.contiguous())
        return self._window_part(e, *(orders[name] for name in self.model.streams))

    @torch.inference_mode()
    def _predict_window(self, pairs: list[_Pair]) -> tuple[np.ndarray, np.ndarray | None]:
        """(T', 6) params and (T',) sigma^2 (None without MC) of one window of cached pairs."""
        m = self.model
        tokens, orders = self._window_tokens(pairs)
        if self.k == 0:
            return m.head(self._temporal_features(tokens, orders))[0].float().cpu().numpy(), None
        features = None if self.stochastic_tokens else self._temporal_features(tokens, orders)  # (1, T', D)
        chunk = self.k if self.passes_per_call is None else max(1, min(int(self.passes_per_call), self.k))
        samples, done = [], 0
        # The draws of mc_dropout_samples for a batch of one window, chunk by chunk under the same
        # seed: the stochastic part's input repeated pass-major (the tokens when they are dropped
        # out, else the regressor's features).
        for d in self._dropouts:
            d.train()
        try:
            with _seeded(self.seed, self.device):
                while done < self.k:
                    n = min(chunk, self.k - done)
                    if self.stochastic_tokens:
                        rep = {name: v.expand(n, *v.shape[1:]) for name, v in (orders or {}).items()}
                        f = self._temporal_features(tokens.expand(n, *tokens.shape[1:]).contiguous(), rep or None)
                    else:
                        f = features.expand(n, *features.shape[1:]).contiguous()  # (n, T', D)
                    samples.append(m.head(f))  # (n, T', 6)
                    done += n
        finally:
            for d in self._dropouts:
                d.eval()
        mu, sigma2 = predictive_moments(torch.cat(samples, 0))  # (T', 6), (T',)
        return mu.float().cpu().numpy(), sigma2.float().cpu().numpy()

    # ------------------------------------------------------------------ the stream
    def _level(self, sigma2: float | None) -> int | None:
        if self.thresholds is None or sigma2 is None:
            return None

        return gate_level(sigma2, self.thresholds)

    def _inputs(self, frame, flow, embedding, group) -> tuple[dict, torch.Tensor | None]:
        t = self._t + 1
        cur = {"frame": _frame_tensor(frame, self.device)}
        if cur["frame"].ndim != 2:
            raise DataError(f"frame {t}: expected a (h, w) frame, got shape {tuple(cur['frame'].shape)}")
        if self._shape is not None and tuple(cur["frame"].shape) != self._shape:
            raise DataError(f"frame {t}: shape {tuple(cur['frame'].shape)}, earlier frames {self._shape}")
        if self.uses_prior:
            if embedding is None or group is None:
                raise DataError(f"frame {t}: this variant needs the frame's embedding and group")
            cur["embedding"] = torch.as_tensor(np.asarray(embedding, dtype=np.float32), device=self.device)
            cur["group"] = torch.as_tensor(np.int64(group), device=self.device)
        flow_t = None
        if self.uses_flow and t > 0:
            if flow is None:
                raise DataError(f"frame {t}: this variant needs the optical flow from frame {t - 1}")
            flow = np.asarray(flow, dtype=np.float32)
            if tuple(flow.shape) != (2, *cur["frame"].shape):
                raise DataError(f"frame {t}: flow has shape {tuple(flow.shape)}, expected {(2, *cur['frame'].shape)}")
            if self.flow_context:  # the window loader's channels: the pair's flow and the recent mean
                self._recent_flows.append(flow)
                flow = np.concatenate([flow, flow_context_mean(np.stack(self._recent_flows))])
            flow_t = torch.as_tensor(flow, device=self.device)
        return cur, flow_t

    def push_from(self, arrays: Mapping[str, np.ndarray], t: int) -> FrameResult | None:
        """``push`` frame ``t`` of a scan's arrays (frames (N, h, w), flow (N-1, 2, h, w), embedding
        (N, E), group (N,)), passing only the inputs this variant reads."""
        return self.push(
            arrays["frames"][t],
            flow=arrays["flow"][t - 1] if self.uses_flow and t > 0 else None,
            embedding=arrays["embedding"][t] if self.uses_prior else None,
            group=arrays["group"][t] if self.uses_prior else None,
        )

    def push(self, frame, flow=None, embedding=None, group=None) -> FrameResult | None:
        """Add the next frame (uint8 (h, w) at model resolution; ``flow`` (2, h, w) from the previous
        frame; ``embedding`` (E,) and ``group`` for variants with priors). Returns None for frame 0."""
        start = time.perf_counter()
        cur, flow_t = self._inputs(frame, flow, embedding, group)
        self._t += 1
        t = self._t
        if t == 0:
            self._prev, self._shape = cur, tuple(cur["frame"].shape)
            return None
        self._pairs.append(self._pair_features(self._prev, cur, flow_t))
        self._prev = cur
        pairs = list(self._pairs)
        params, sigma2 = self._predict_window(pairs)  # (T', 6), (T',)
        first = t - len(pairs)  # pair index of the window's first pair
        s2_last = None if sigma2 is None else float(sigma2[-1])
        immediate = PairResult(t - 1, params[-1].astype(np.float64), s2_last, self._level(s2_last))

        self._pose = self._pose @ params_to_matrix(immediate.params[None])[0]
        final: list[PairResult] = []
        if len(pairs) == self.window - 1:  # a full window: part of the window predictor's average
            self._full_seen = True
            for j in range(len(pairs)):
                acc = self._sums.setdefault(first + j, np.zeros(8))
                acc[:6] += params[j]
                acc[6] += 0.0 if sigma2 is None else sigma2[j]
                acc[7] += 1
            final = self._pop_final(upto=first)  # no later window starts at or before `first`
        else:
            self._last_growing = [
                PairResult(first + j, params[j].astype(np.float64), None if sigma2 is None else float(sigma2[j]))
                for j in range(len(pairs))
            ]
        return FrameResult(t, immediate, self._pose.copy(), final, time.perf_counter() - start)

    def _pop_final(self, upto: int) -> list[PairResult]:
        out = []
        for p in range(self._final_upto + 1, upto + 1):
            acc = self._sums.pop(p)
            s2 = float(acc[6] / acc[7]) if self.k > 0 else None
            out.append(PairResult(p, acc[:6] / acc[7], s2, self._level(s2)))
        self._final_upto = max(self._final_upto, upto)
        return out

    def finish(self) -> list[PairResult]:
        """The scan ended: the pairs not yet final. A scan shorter than the window is one window of
        the whole scan, as in the window predictor."""
        if not self._full_seen:
            out = []
            for r in self._last_growing or []:
                out.append(PairResult(r.pair, r.params, r.sigma2, self._level(r.sigma2)))
            self._final_upto = self._t - 1
            return out
        return self._pop_final(upto=self._t - 1)


# --------------------------------------------------------------------------- a whole scan
@dataclass
class StreamedScan:
    final_params: np.ndarray  # (N-1, 6) = the window predictor with stride 1
    final_sigma2: np.ndarray | None  # (N-1,)
    final_level: np.ndarray | None  # (N-1,) int8
    immediate_params: np.ndarray  # (N-1, 6) causal estimates
    immediate_sigma2: np.ndarray | None  # (N-1,)
    causal_global: np.ndarray  # (N, 4, 4) T_{0<-t} from the immediate estimates
    seconds: np.ndarray  # (N,) wall time of each push (frame 0 included)


def stream_scan(predictor: StreamingPredictor, arrays: Mapping[str, np.ndarray]) -> StreamedScan:
    """Push every frame of one scan (arrays of a ``training.data.Scan``: frames (N, h, w) uint8,
    flow (N-1, 2, h, w), embedding (N, E), group (N,)) through ``predictor``, in order."""
    frames = np.asarray(arrays["frames"])
    n = len(frames)
    if n < 2:
        raise DataError(f"a scan needs at least 2 frames, got {n}")
    predictor.reset()
    seconds, immediate, final, poses = np.zeros(n), [], [], [np.eye(4)]
    for t in range(n):
        start = time.perf_counter()
        res = predictor.push_from(arrays, t)
        seconds[t] = time.perf_counter() - start
        if res is not None:
            immediate.append(res.immediate)
            final += res.final
            poses.append(res.pose)
    final += predictor.finish()
    final.sort(key=lambda r: r.pair)
    if [r.pair for r in final] != list(range(n - 1)):
        raise RuntimeError("streaming lost a pair")  # pragma: no cover - an internal invariant
    mc = predictor.k > 0
    return StreamedScan(
        final_params=np.stack([r.params for r in final]),
        final_sigma2=np.array([r.sigma2 for r in final]) if mc else None,
        final_level=np.array([r.level for r in final], dtype=np.int8) if predictor.thresholds is not None else None,
        immediate_params=np.stack([r.params for r in immediate]),
        immediate_sigma2=np.array([r.sigma2 for r in immediate]) if mc else None,
        causal_global=np.stack(poses),
        seconds=seconds,
    )
