"""The intent model: a GRU encoder stepping once per frame and a transpose-convolution decoder.

``IntentGRU`` follows the paper's recurrent convolutional network: the (normalised) feature vector of
each frame goes through a GRU; the hidden state is decoded by a linear layer to a small base map and
two stride-2 transpose convolutions, cropped to the configured n x m grid, with a sigmoid output.
The base map is ceil(n/4) x ceil(m/4), so any grid works (5 x 10 decodes 2x3 -> 8x12 -> crop 5x10,
10 x 20 decodes 3x5 -> 12x20 -> crop 10x20).

``CausalTransformer`` is the non-recurrent ablation: the same decoder on top of a small causal
transformer over the sequence so far.

``FeatureNormalizer`` turns a raw feature frame (``Features.f``, ``Features.valid``) into the model
input: the selected columns standardised with the training mean/std, invalid or non-finite entries
set to 0 (the mean), with the validity flags appended as extra inputs.

No zenoh here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


# =============================================================================================
# feature normalisation
# =============================================================================================
@dataclass
class FeatureNormalizer:
    """Standardises the selected feature columns; invalid entries become 0 plus a 0 validity flag."""

    mean: np.ndarray  # float32[k'] over the selected columns
    std: np.ndarray  # float32[k']
    columns: np.ndarray  # int64[k'] indices into the raw feature vector
    feature_size: int  # k: the raw feature vector's length
    clip: float = 8.0

    @property
    def input_size(self) -> int:
        return 2 * len(self.columns)

    @classmethod
    def fit(cls, f: np.ndarray, valid: np.ndarray, columns: np.ndarray | None = None) -> "FeatureNormalizer":
        """Mean/std of each selected column over the valid, finite entries of f[N, k]."""
        f = np.asarray(f, dtype=np.float64)
        valid = np.asarray(valid, dtype=bool) & np.isfinite(f)
        k = f.shape[1]
        cols = np.arange(k) if columns is None else np.asarray(columns, dtype=np.int64)
        mean = np.zeros(len(cols))
        std = np.ones(len(cols))
        for n, c in enumerate(cols):
            v = f[valid[:, c], c]
            if v.size:
                mean[n] = v.mean()
                std[n] = max(v.std(), 1e-6)
        return cls(mean.astype(np.float32), std.astype(np.float32), cols, k)

    def transform(self, f: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """float32[..., 2k'] model input from raw f[..., k] and valid[..., k]."""
        f = np.asarray(f, dtype=np.float32)[..., self.columns]
        ok = np.asarray(valid, dtype=bool)[..., self.columns] & np.isfinite(f)
        z = np.where(ok, (np.nan_to_num(f) - self.mean) / self.std, 0.0)
        z = np.clip(z, -self.clip, self.clip)
        return np.concatenate([z, ok.astype(np.float32)], axis=-1).astype(np.float32)

    def to_dict(self) -> dict:
        return {"mean": torch.from_numpy(self.mean.copy()), "std": torch.from_numpy(self.std.copy()),
                "columns": torch.from_numpy(self.columns.copy()), "feature_size": int(self.feature_size),
                "clip": float(self.clip)}

    @classmethod
    def from_dict(cls, d: dict) -> "FeatureNormalizer":
        return cls(np.asarray(d["mean"], dtype=np.float32), np.asarray(d["std"], dtype=np.float32),
                   np.asarray(d["columns"], dtype=np.int64), int(d["feature_size"]), float(d.get("clip", 8.0)))


# =============================================================================================
# decoder
# =============================================================================================
class MapDecoder(nn.Module):
    """Encoded state [..., hidden] -> sigmoid map [..., n, m] by transpose convolutions."""

    def __init__(self, hidden: int, n: int, m: int, channels: int = 32) -> None:
        super().__init__()
        self.n, self.m, self.c = n, m, channels
        self.bh, self.bw = math.ceil(n / 4), math.ceil(m / 4)
        self.fc = nn.Linear(hidden, channels * self.bh * self.bw)
        self.up = nn.Sequential(
            nn.ReLU(),
            nn.ConvTranspose2d(channels, channels // 2, kernel_size=4, stride=2, padding=1),
            nn.ReLU(),
            nn.ConvTranspose2d(channels // 2, 1, kernel_size=4, stride=2, padding=1),
        )

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        lead = z.shape[:-1]
        x = self.fc(z.reshape(-1, z.shape[-1])).view(-1, self.c, self.bh, self.bw)
        x = self.up(x)[:, 0, : self.n, : self.m]
        return torch.sigmoid(x).reshape(*lead, self.n, self.m)


# =============================================================================================
# models
# =============================================================================================
class IntentGRU(nn.Module):
    """GRU encoder + transpose-convolution decoder; `step` runs one frame keeping the hidden state."""

    arch = "gru"

    def __init__(self, input_size: int, n: int, m: int, hidden: int = 64, layers: int = 1,
                 channels: int = 32, dropout: float = 0.0) -> None:
        super().__init__()
        self.kwargs = dict(input_size=input_size, n=n, m=m, hidden=hidden, layers=layers,
                           channels=channels, dropout=dropout)
        self.inp = nn.Sequential(nn.Linear(input_size, hidden), nn.Tanh())
        self.gru = nn.GRU(hidden, hidden, num_layers=layers, batch_first=True,
                          dropout=dropout if layers > 1 else 0.0)
        self.drop = nn.Dropout(dropout)
        self.decoder = MapDecoder(hidden, n, m, channels)

    def forward(self, x: torch.Tensor, h: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """x: float[B, L, D] -> (maps float[B, L, n, m], final hidden state)."""
        out, h = self.gru(self.inp(x), h)
        return self.decoder(self.drop(out)), h

    def init_state(self, batch: int = 1) -> torch.Tensor:
        return torch.zeros(self.kwargs["layers"], batch, self.kwargs["hidden"])

    def step(self, x: torch.Tensor, state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """One frame x: float[B, D] -> (maps float[B, n, m], new state)."""
        maps, h = self.forward(x[:, None, :], state)
        return maps[:, 0], h


class CausalTransformer(nn.Module):
    """Non-recurrent ablation: a small causal transformer encoder + the same decoder.

    `step` keeps the inputs seen so far (up to ``max_len``, then a sliding window) and recomputes the
    last position; it equals whole-sequence inference within the window.
    """

    arch = "transformer"

    def __init__(self, input_size: int, n: int, m: int, hidden: int = 64, layers: int = 2,
                 heads: int = 4, channels: int = 32, dropout: float = 0.0, max_len: int = 256) -> None:
        super().__init__()
        self.kwargs = dict(input_size=input_size, n=n, m=m, hidden=hidden, layers=layers, heads=heads,
                           channels=channels, dropout=dropout, max_len=max_len)
        self.max_len = max_len
        self.inp = nn.Linear(input_size, hidden)
        self.pos = nn.Parameter(torch.zeros(max_len, hidden))
        nn.init.normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(hidden, heads, dim_feedforward=2 * hidden, dropout=dropout,
                                           batch_first=True, norm_first=True)
        self.enc = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.decoder = MapDecoder(hidden, n, m, channels)

    def forward(self, x: torch.Tensor, h: object = None) -> tuple[torch.Tensor, None]:
        L = x.shape[1]
        if L > self.max_len:  # longer than the positional table: slide a window per output frame
            outs = [self.forward(x[:, max(0, t + 1 - self.max_len): t + 1])[0][:, -1] for t in range(L)]
            return torch.stack(outs, 1), None
        z = self.inp(x) + self.pos[:L]
        mask = nn.Transformer.generate_square_subsequent_mask(L, device=x.device)
        z = self.enc(z, mask=mask, is_causal=True)
        return self.decoder(z), None

    def init_state(self, batch: int = 1) -> torch.Tensor:
        return torch.zeros(batch, 0, self.kwargs["input_size"])

    def step(self, x: torch.Tensor, state: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        seq = x[:, None, :] if state is None else torch.cat([state, x[:, None, :]], 1)
        seq = seq[:, -self.max_len:]
        maps, _ = self.forward(seq)
        return maps[:, -1], seq


ARCHS = {"gru": IntentGRU, "transformer": CausalTransformer}


def build_model(arch: str, **kwargs) -> nn.Module:
    if arch not in ARCHS:
        raise ValueError(f"unknown model arch {arch!r}; one of {sorted(ARCHS)}")
    return ARCHS[arch](**kwargs)
