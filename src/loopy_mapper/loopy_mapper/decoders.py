"""The MLP decoders of Point-SLAM / Loopy-SLAM and their learnable Gaussian Fourier positional encodings.

h (geometry): occupancy logit from PE(x) and the interpolated geometry feature, 5 layers of width 32, a skip
at layer 2, the feature injected at every layer (NICE-SLAM's fine-decoder layout). Pretrained, frozen in SLAM.
g (colour): RGB from PE(x) and the interpolated colour feature, 5 layers of width 128 (the paper's decoder
size; ``color_hidden``, 32 in the cpu preset, docs/deviations.md), ReLU (as NICE-SLAM's decoders; Softplus
cost 2.7x the time), optimised during mapping. Both PEs stay
learnable (paper Sec. 3.1). Parameters are stored as plain typed arrays
(safetensors), never pickles.
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file
from safetensors.torch import save as safetensors_bytes
from torch import nn

from loopy_msgs_py.output_files import write_bytes


class GaussianFourierFeatures(nn.Module):
    """gamma(x) = [sin(2 pi B x), cos(2 pi B x)] with a learnable B ~ N(0, sigma^2) (Tancik et al. 2020)."""

    def __init__(self, n_freq: int = 16, sigma: float = 1.0, generator: torch.Generator | None = None):
        super().__init__()
        self.B = nn.Parameter(torch.randn(3, n_freq, generator=generator) * sigma)

    @property
    def dim(self) -> int:
        return 2 * self.B.shape[1]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        proj = 2 * torch.pi * (x @ self.B)
        return torch.cat([torch.sin(proj), torch.cos(proj)], dim=-1)


ROW_BUCKET = 1024


class FeatureMLP(nn.Module):
    """MLP on PE(x) with the interpolated feature added at every layer and PE(x) re-fed after a skip layer.
    ``compute_dtype`` (None: float32) is the dtype of its layers' matmuls under autocast; the encoding (whose
    phases reach tens of radians, beyond bfloat16's resolution) and the output stay float32."""

    compute_dtype: torch.dtype | None = None

    def __init__(self, pe: GaussianFourierFeatures, feature_dim: int, hidden: int, layers: int, out_dim: int,
                 skips=(2,)):
        super().__init__()
        self.pe, self.skips = pe, set(skips)
        ins = [pe.dim] + [hidden + (pe.dim if i in self.skips else 0) for i in range(layers - 1)]
        self.linears = nn.ModuleList(nn.Linear(i, hidden) for i in ins)
        self.feature_linears = nn.ModuleList(nn.Linear(feature_dim, hidden) for _ in range(layers))
        self.out = nn.Linear(hidden, out_dim)
        self.act = nn.ReLU()

    def forward(self, x: torch.Tensor, feature: torch.Tensor) -> torch.Tensor:
        e = self.pe(x)
        with torch.autocast(x.device.type, self.compute_dtype, enabled=self.compute_dtype is not None):
            n = len(e)
            if self.compute_dtype is not None:
                # cast once, not at each layer that reads them; rows padded to a multiple of ROW_BUCKET:
                # oneDNN keeps kernels per matmul shape, 1.2 GB over 400 row counts (the colour stage's vary)
                pad = (0, 0, 0, -n % ROW_BUCKET)
                e = nn.functional.pad(e.to(self.compute_dtype), pad)
                feature = nn.functional.pad(feature.to(self.compute_dtype), pad)
            h = e
            for i, (lin, flin) in enumerate(zip(self.linears, self.feature_linears)):
                h = self.act(lin(h)) + flin(feature)
                if i in self.skips:
                    h = torch.cat([e, h], dim=-1)
            return self.out(h)[:n].float()


class Decoders(nn.Module):
    def __init__(self, feature_dim: int = 32, seed: int = 0, color_hidden: int = 128):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.geometry = FeatureMLP(GaussianFourierFeatures(16, 1.0, g), feature_dim, 32, 5, 1, skips=(2,))
        self.color = FeatureMLP(GaussianFourierFeatures(16, 1.0, g), feature_dim, color_hidden, 5, 3, skips=(2,))

    def occupancy_logit(self, x: torch.Tensor, f_geo: torch.Tensor) -> torch.Tensor:
        return self.geometry(x, f_geo).squeeze(-1)

    def rgb(self, x: torch.Tensor, f_col: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.color(x, f_col))

    @contextmanager
    def computing_in(self, dtype: torch.dtype | None):
        """Both MLPs' matmuls in ``dtype`` (None: float32) inside the block."""
        self.geometry.compute_dtype = self.color.compute_dtype = dtype
        try:
            yield
        finally:
            self.geometry.compute_dtype = self.color.compute_dtype = None

    def freeze_geometry(self) -> None:
        """SLAM mode: the geometry MLP is fixed, its positional encoding is not."""
        for name, p in self.geometry.named_parameters():
            p.requires_grad_(name.startswith('pe.'))

    def mlp_parameters(self, which: str) -> list[nn.Parameter]:
        mlp = self.geometry if which == 'geometry' else self.color
        return [p for n, p in mlp.named_parameters() if not n.startswith('pe.')]

    def arrays(self) -> dict[str, np.ndarray]:
        """Every tensor as a float32 array (for safetensors files and the wire)."""
        return {k: v.detach().cpu().numpy().astype(np.float32) for k, v in self.state_dict().items()}

    def load_arrays(self, arrays: dict[str, np.ndarray]) -> 'Decoders':
        state = self.state_dict()
        if set(arrays) != set(state) or any(tuple(arrays[k].shape) != tuple(state[k].shape) for k in state):
            raise ValueError('decoder tensors do not match this architecture')
        with torch.no_grad():
            for k, v in state.items():
                v.copy_(torch.as_tensor(arrays[k]))
        return self

    def save(self, path: str | Path) -> None:
        write_bytes(path, safetensors_bytes({k: v.detach().cpu().contiguous() for k, v in self.state_dict().items()}))

    def load(self, path: str | Path, only: str | None = None) -> 'Decoders':
        """Load all tensors, or only those under ``only`` ('geometry', 'color')."""
        state = load_file(str(path))
        if only is not None:
            state = {k: v for k, v in state.items() if k.startswith(only + '.')}
        missing = set(state) - set(self.state_dict())
        if missing:
            raise ValueError(f'{path}: unexpected tensors {sorted(missing)[:5]}')
        self.load_state_dict(state, strict=only is None)
        return self


PRECISIONS = ('float32', 'bfloat16', 'auto')


def mapping_dtype(precision: str, device: str | torch.device) -> torch.dtype | None:
    """The matmul dtype a precision setting asks for on ``device`` (None: float32). 'auto' is bfloat16 only
    where the device computes it natively (a CPU with AVX512-BF16 or AMX, a CUDA GPU that supports it):
    elsewhere torch emulates it, slower than float32."""
    if precision not in PRECISIONS:
        raise ValueError(f'mapping precision must be one of {PRECISIONS}, got {precision!r}')
    if precision == 'float32':
        return None
    if precision == 'bfloat16':
        return torch.bfloat16
    device = torch.device(device)
    if device.type == 'cuda':
        native = torch.cuda.is_bf16_supported()
    else:
        native = any(getattr(torch.cpu, name, lambda: False)()
                     for name in ('_is_avx512_bf16_supported', '_is_amx_tile_supported'))
    return torch.bfloat16 if native else None


PRETRAINED_GEOMETRY = Path(__file__).with_name('weights') / 'geometry_decoder.safetensors'


def make_decoders(feature_dim: int = 32, seed: int = 0, device: str = 'cpu', pretrained: bool = True,
                  color_hidden: int = 128) -> Decoders:
    dec = Decoders(feature_dim, seed, color_hidden)
    if pretrained:
        if not PRETRAINED_GEOMETRY.exists():
            raise FileNotFoundError(f'{PRETRAINED_GEOMETRY} missing: run loopy-pretrain-decoder')
        dec.load(PRETRAINED_GEOMETRY, only='geometry')
    dec.freeze_geometry()
    return dec.to(device)


def decoders_for(cfg) -> Decoders:
    """The decoders a SlamConfig asks for (feature size, colour width, seed, device), as a session maps with."""
    return make_decoders(cfg.points.feature_dim, cfg.seed, cfg.device, color_hidden=cfg.points.color_hidden)
