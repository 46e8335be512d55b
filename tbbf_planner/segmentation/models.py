"""Therblig segmentation networks: MGSF and the baselines of Table II, on one code path.

Every model maps a batch of normalised feature sequences ``x: (B, n, d)`` and a validity mask
``mask: (B, n)`` bool (True on real frames, False on padding) to per-frame class logits
``(B, n, 7)`` (one per :class:`~tbbf_planner.therbligs.Therblig`). Padding never influences real
frames: recurrent branches run on packed sequences, attention uses a key-padding mask, convolutions
zero the padded frames after every layer and pooled summaries average over valid frames only.
Models with several outputs (MS-TCN's stages) return the list of stage logits from
:meth:`forward_all`; :meth:`forward` always returns the final logits.

:data:`MODELS` maps a model name to its constructor ``(n_features) -> nn.Module``; all models are
sized to the same order of parameters (0.10–0.20 M; MGSF, with two branches and the fusion, is the
largest) with their default hyper-parameters, none tuned per model.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence

from tbbf_planner.therbligs import NUM_THERBLIGS

__all__ = ["MODELS", "MGSF", "TCN", "MSTCN", "BiLSTMSeg", "TransformerSeg", "AdaptiveDF", "build_model"]


# ----------------------------------------------------------------------------- branches
class _BiLSTM(nn.Module):
    """Bidirectional LSTM over valid frames; output ``(B, n, 2*hidden)``, zero on padding."""

    def __init__(self, d_in: int, hidden: int, layers: int = 1):
        super().__init__()
        self.lstm = nn.LSTM(d_in, hidden, num_layers=layers, batch_first=True, bidirectional=True)
        self.out_dim = 2 * hidden

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        lengths = mask.sum(1)
        if bool((lengths == x.shape[1]).all()):
            h, _ = self.lstm(x)
            return h
        packed = pack_padded_sequence(x, lengths.cpu(), batch_first=True, enforce_sorted=False)
        h, _ = self.lstm(packed)
        h, _ = pad_packed_sequence(h, batch_first=True, total_length=x.shape[1])
        return h


def _sinusoid(n: int, d: int, device) -> torch.Tensor:
    pos = torch.arange(n, device=device, dtype=torch.float32)[:, None]
    i = torch.arange(0, d, 2, device=device, dtype=torch.float32)
    ang = pos / torch.pow(10000.0, i / d)
    pe = torch.zeros(n, d, device=device)
    pe[:, 0::2] = torch.sin(ang)
    pe[:, 1::2] = torch.cos(ang[:, : d // 2])
    return pe


class _Encoder(nn.Module):
    """Transformer encoder over ``stride``-frame tokens; output ``(B, n, d_model)`` per frame.

    Frames are grouped into tokens of ``stride`` frames by a strided convolution (attention over
    ``n / stride`` tokens costs ``stride**2`` less), sinusoidal positions are added, and the encoded
    tokens are brought back to frame rate by repetition plus a per-frame linear skip of the input, so
    frame-level detail survives. Padding is masked as keys (a token is padding when all its frames are).
    """

    def __init__(self, d_in: int, d_model: int = 64, heads: int = 4, layers: int = 2, ff: int = 128,
                 dropout: float = 0.1, stride: int = 2):
        super().__init__()
        self.stride = stride
        self.tok = nn.Conv1d(d_in, d_model, stride, stride=stride)
        self.skip = nn.Linear(d_in, d_model)
        layer = nn.TransformerEncoderLayer(d_model, heads, ff, dropout, batch_first=True)
        self.enc = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out_dim = d_model

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        B, n, _ = x.shape
        k = self.stride
        pad_n = (-n) % k
        xm = x * mask[..., None]
        if pad_n:
            xm = torch.nn.functional.pad(xm, (0, 0, 0, pad_n))
            mk = torch.nn.functional.pad(mask, (0, pad_n))
        else:
            mk = mask
        tok = self.tok(xm.transpose(1, 2)).transpose(1, 2)  # (B, n_tok, d)
        tmask = mk.view(B, -1, k).any(-1)
        h = tok + _sinusoid(tok.shape[1], self.out_dim, x.device)
        pad = None if bool(tmask.all()) else ~tmask
        h = self.enc(h, src_key_padding_mask=pad)
        h = h.repeat_interleave(k, dim=1)[:, :n]
        return (h + self.skip(x)) * mask[..., None]


def _masked_mean(h: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    m = mask[..., None].to(h.dtype)
    return (h * m).sum(1) / m.sum(1).clamp_min(1.0)


# ----------------------------------------------------------------------------- MGSF family
class MGSF(nn.Module):
    """Meta-RGate SynerFusion (paper Sec. III-B, Algorithm 1), with the recursion made non-trivial.

    Branches: a BiLSTM ``h^L_i`` and a Transformer encoder ``h^T_i`` over the same input; their
    states are concatenated per frame, ``c_i = [h^L_i; h^T_i]``.

    Meta vector. The novel tasks carry no task id, so ``M`` cannot be a per-task embedding. Here
    ``M = M_0 + MLP([mean_i x_i; std_i x_i; mean_i c_i])``: a learned base vector plus a summary of
    THIS sequence (masked mean and standard deviation of the normalised input features and the mean
    fused-branch state over its valid frames). It therefore exists for any demonstration, seen task
    or not, and lets the fusion adapt to the task's character (e.g. how force-heavy its Use is).

    Gates. As printed, Algorithm 1 computes ``G = σ(W_g c_i + b_g)`` with ``(W_g, b_g) = f(M)``
    fixed across the ``T`` steps and updates ``F ← G ⊙ c_i + (1 − G) ⊙ F``: with ``c_i`` and
    ``G`` constant, ``T`` steps equal one step with gate ``1 − (1 − G)^T``, so the recursion
    collapses. Here each step ``t`` can do something different:

    * the meta network emits a step-specific modulation ``(s_t, b_t) = f_t(M)`` (so
      ``W_g^{(t)} = diag(s_t) W_g`` and ``b_g^{(t)} = b_t`` — gate parameters from the meta vector,
      different for every step, FiLM-style low-rank rather than a full generated matrix);
    * the gate sees the current fusion state: ``G_t = σ(diag(s_t) W_g [c_i; F^{(t-1)}] + b_t)``;
    * the candidate it admits is a projection of ``c_i`` conditioned on ``F``:
      ``ĉ_t = tanh(W_c c_i + U F^{(t-1)})``; then ``F^{(t)} = G_t ⊙ ĉ_t + (1 − G_t) ⊙ F^{(t-1)}``;

    ``F^{(0)} = W_0 c_i``. A classifier maps ``F^{(T)}`` to the 7 therblig logits (trained with BCE on
    one-hot labels, as the paper).

    Ablations on the same code: ``use_meta=False`` is GrNT (gated recursive fusion whose per-step
    gate parameters are plain learned parameters, no meta network).

    A third branch (``tcn_channels > 0``, the model ``MGSF+TCN``): a non-causal dilated temporal
    convolution stack (the TCN baseline's stage without its classifier, dilations 1..2^(L-1)) whose
    per-frame state joins ``c_i = [h^L_i; h^T_i; h^C_i]``; the meta vector and the gated fusion are
    unchanged. The paper's two branches are a recurrent and an attention encoder; neither sees the
    local shape of a signal over a fixed receptive field the way a convolution does, and the TCN
    baseline, with that alone, beat the two-branch MGSF on this data (see the model card).
    """

    def __init__(self, n_features: int, *, lstm_hidden: int = 48, d_model: int = 64, fusion_dim: int = 96,
                 steps: int = 3, meta_dim: int = 32, use_meta: bool = True, dropout: float = 0.1,
                 tcn_channels: int = 0, tcn_layers: int = 8):
        super().__init__()
        self.lstm = _BiLSTM(n_features, lstm_hidden)
        self.enc = _Encoder(n_features, d_model, dropout=dropout)
        self.tcn = _TCNBranch(n_features, tcn_channels, tcn_layers, dropout) if tcn_channels > 0 else None
        c_dim = self.lstm.out_dim + self.enc.out_dim + (tcn_channels if self.tcn is not None else 0)
        self.steps, self.use_meta, self.fusion_dim = steps, use_meta, fusion_dim
        self.f0 = nn.Linear(c_dim, fusion_dim)
        self.w_gate = nn.Linear(c_dim + fusion_dim, fusion_dim, bias=False)
        self.w_cand = nn.Linear(c_dim, fusion_dim)
        self.u_cand = nn.Linear(fusion_dim, fusion_dim, bias=False)
        if use_meta:
            self.m0 = nn.Parameter(torch.zeros(meta_dim))
            self.meta_in = nn.Sequential(nn.Linear(2 * n_features + c_dim, meta_dim), nn.Tanh(),
                                         nn.Linear(meta_dim, meta_dim))
            self.meta_out = nn.Linear(meta_dim, steps * 2 * fusion_dim)
            nn.init.zeros_(self.meta_out.weight)
            with torch.no_grad():  # start at s_t = 1, b_t = 0
                self.meta_out.bias.view(steps, 2, fusion_dim)[:, 0].fill_(1.0)
                self.meta_out.bias.view(steps, 2, fusion_dim)[:, 1].zero_()
        else:
            self.gate_scale = nn.Parameter(torch.ones(steps, fusion_dim))
            self.gate_bias = nn.Parameter(torch.zeros(steps, fusion_dim))
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(fusion_dim, NUM_THERBLIGS)

    def meta_vector(self, x: torch.Tensor, c: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``M (B, meta_dim)`` from the sequence's own summary (see the class docstring)."""
        mu = _masked_mean(x, mask)
        sd = (_masked_mean((x - mu[:, None]) ** 2, mask) + 1e-6).sqrt()
        return self.m0 + self.meta_in(torch.cat([mu, sd, _masked_mean(c, mask)], -1))

    def gate_params(self, x, c, mask) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-step gate modulation ``(s, b)``, each ``(B, T, fusion_dim)``."""
        B = x.shape[0]
        if self.use_meta:
            p = self.meta_out(self.meta_vector(x, c, mask)).view(B, self.steps, 2, self.fusion_dim)
            return p[:, :, 0], p[:, :, 1]
        return (self.gate_scale.expand(B, -1, -1), self.gate_bias.expand(B, -1, -1))

    def forward(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        parts = [self.lstm(x, mask), self.enc(x, mask)]
        if self.tcn is not None:
            parts.append(self.tcn(x, mask))
        c = torch.cat(parts, -1)
        c = self.drop(c)
        s, b = self.gate_params(x, c, mask)
        F = self.f0(c)
        wc = self.w_cand(c)
        for t in range(self.steps):
            G = torch.sigmoid(s[:, t, None] * self.w_gate(torch.cat([c, F], -1)) + b[:, t, None])
            cand = torch.tanh(wc + self.u_cand(F))
            F = G * cand + (1 - G) * F
        return self.head(self.drop(F))


class AdaptiveDF(nn.Module):
    """Adaptive dual fusion without a gate (the paper's "Adaptive-DF (no gate)" ablation).

    Both branches are projected to ``fusion_dim`` and mixed with learned, input-independent
    per-channel weights ``α = softmax(a)``: ``F = α_L ⊙ P_L h^L + α_T ⊙ P_T h^T``.
    """

    def __init__(self, n_features: int, *, lstm_hidden: int = 48, d_model: int = 64, fusion_dim: int = 96,
                 dropout: float = 0.1):
        super().__init__()
        self.lstm = _BiLSTM(n_features, lstm_hidden)
        self.enc = _Encoder(n_features, d_model, dropout=dropout)
        self.p_l = nn.Linear(self.lstm.out_dim, fusion_dim)
        self.p_t = nn.Linear(self.enc.out_dim, fusion_dim)
        self.a = nn.Parameter(torch.zeros(2, fusion_dim))
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(fusion_dim, NUM_THERBLIGS)

    def forward(self, x, mask):
        w = torch.softmax(self.a, 0)
        F = torch.tanh(w[0] * self.p_l(self.lstm(x, mask)) + w[1] * self.p_t(self.enc(x, mask)))
        return self.head(self.drop(F))


class BiLSTMSeg(nn.Module):
    """BiLSTM baseline (two layers) with a per-frame linear classifier."""

    def __init__(self, n_features: int, *, hidden: int = 64, layers: int = 2, dropout: float = 0.1):
        super().__init__()
        self.lstm = _BiLSTM(n_features, hidden, layers)
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(self.lstm.out_dim, NUM_THERBLIGS)

    def forward(self, x, mask):
        return self.head(self.drop(self.lstm(x, mask)))


class TransformerSeg(nn.Module):
    """Transformer-encoder backbone without fusion (the paper's "Backbone (no fusion)")."""

    def __init__(self, n_features: int, *, d_model: int = 64, layers: int = 3, dropout: float = 0.1):
        super().__init__()
        self.enc = _Encoder(n_features, d_model, layers=layers, dropout=dropout)
        self.drop = nn.Dropout(dropout)
        self.head = nn.Linear(d_model, NUM_THERBLIGS)

    def forward(self, x, mask):
        return self.head(self.drop(self.enc(x, mask)))


# ----------------------------------------------------------------------------- temporal convolutions
class _DilatedResidual(nn.Module):
    def __init__(self, ch: int, dilation: int, dropout: float):
        super().__init__()
        self.conv = nn.Conv1d(ch, ch, 3, padding=dilation, dilation=dilation)
        self.out = nn.Conv1d(ch, ch, 1)
        self.drop = nn.Dropout(dropout)

    def forward(self, h, m):  # h (B, C, n), m (B, 1, n)
        return (h + self.drop(self.out(torch.relu(self.conv(h))))) * m


class _TCNBranch(nn.Module):
    """A dilated residual stack (dilations 1..2^(L-1)) as a branch: ``(B, n, d)`` -> ``(B, n, ch)``,
    zero on padding."""

    def __init__(self, d_in: int, ch: int, layers: int, dropout: float):
        super().__init__()
        self.inp = nn.Conv1d(d_in, ch, 1)
        self.layers = nn.ModuleList(_DilatedResidual(ch, 2 ** i, dropout) for i in range(layers))
        self.out_dim = ch

    def features(self, x, m):  # x (B, d, n), m (B, 1, n) -> (B, ch, n)
        h = self.inp(x) * m
        for layer in self.layers:
            h = layer(h, m)
        return h

    def forward(self, x, mask):
        return self.features(x.transpose(1, 2), mask[:, None].to(x.dtype)).transpose(1, 2)


class _SingleStage(_TCNBranch):
    """One MS-TCN stage: the dilated stack and a per-frame classifier, on ``(B, d, n)``."""

    def __init__(self, d_in: int, ch: int, layers: int, dropout: float):
        super().__init__(d_in, ch, layers, dropout)
        self.head = nn.Conv1d(ch, NUM_THERBLIGS, 1)

    def forward(self, x, m):  # x (B, d, n)
        return self.head(self.features(x, m)) * m


class TCN(nn.Module):
    """Non-causal dilated temporal convolutional network (one MS-TCN-style stage, dilations 1..2^(L-1))."""

    def __init__(self, n_features: int, *, channels: int = 64, layers: int = 8, dropout: float = 0.1):
        super().__init__()
        self.stage = _SingleStage(n_features, channels, layers, dropout)

    def forward(self, x, mask):
        m = mask[:, None].to(x.dtype)
        return self.stage(x.transpose(1, 2), m).transpose(1, 2)


class MSTCN(nn.Module):
    """MS-TCN (Farha & Gall, CVPR 2019): a first dilated stage on the features, then refinement stages
    on the previous stage's class probabilities; :meth:`forward_all` returns every stage's logits
    (training applies the loss to each stage, as the original)."""

    def __init__(self, n_features: int, *, stages: int = 3, channels: int = 32, layers: int = 8,
                 dropout: float = 0.1):
        super().__init__()
        self.stages = nn.ModuleList([_SingleStage(n_features, channels, layers, dropout)] +
                                    [_SingleStage(NUM_THERBLIGS, channels, layers, dropout)
                                     for _ in range(stages - 1)])

    def forward_all(self, x, mask) -> list[torch.Tensor]:
        m = mask[:, None].to(x.dtype)
        h = x.transpose(1, 2)
        outs = []
        for i, st in enumerate(self.stages):
            h = st(h if i == 0 else torch.softmax(h, 1) * m, m)
            outs.append(h.transpose(1, 2))
        return outs

    def forward(self, x, mask):
        return self.forward_all(x, mask)[-1]


#: Model name -> constructor ``(n_features) -> nn.Module``.
MODELS: dict[str, Callable[[int], nn.Module]] = {
    "MGSF": lambda d: MGSF(d),
    "MGSF+TCN": lambda d: MGSF(d, tcn_channels=48),
    "GrNT": lambda d: MGSF(d, use_meta=False),
    "Adaptive-DF": lambda d: AdaptiveDF(d),
    "Transformer": lambda d: TransformerSeg(d),
    "BiLSTM": lambda d: BiLSTMSeg(d),
    "TCN": lambda d: TCN(d),
    "MS-TCN": lambda d: MSTCN(d),
}


def build_model(name: str, n_features: int) -> nn.Module:
    """Construct the model called ``name`` (a key of :data:`MODELS`)."""
    from tbbf_planner.errors import ValidationError

    if name not in MODELS:
        raise ValidationError(f"unknown model {name!r}", field="model", expected="one of " + ", ".join(MODELS))
    return MODELS[name](n_features)


def n_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


