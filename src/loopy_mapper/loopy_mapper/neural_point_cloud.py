"""The neural point cloud of Point-SLAM: anchored points with geometry and colour features.

Positions stay fixed once added (corrections move a whole submap rigidly); features are optimised.
Neighbour search is a scipy cKDTree (measured at about 0.2 s for 100k queries against 300k points on this
machine, as fast as open3d.core.nns and hundreds of times faster than brute force in torch).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree


def search_workers() -> int:
    """The neighbour search runs on as many threads as torch: one in the capture's mapper (its CPU is shared
    with the other nodes), all of the end of capture's, where it was half of every render on one thread."""
    return max(torch.get_num_threads(), 1)


@dataclass
class Neighbours:
    """KNN of sample positions: indices into the cloud (-1 where none), per-query counts, and where each
    query's weights reach zero: at the (K+1)-th nearest point (``next_index``) or, without one inside the
    radius, at the radius."""
    index: torch.Tensor      # (Q, K) long, -1 = no neighbour
    count: torch.Tensor      # (Q,) neighbours within radius
    next_index: torch.Tensor  # (Q,) long, the (K+1)-th nearest point within radius, -1 = none
    radius: torch.Tensor     # (Q,) float, the query radius

    def valid(self, min_neighbors: int) -> torch.Tensor:
        return self.count >= min_neighbors

    def rows(self, keep: torch.Tensor) -> 'Neighbours':
        return Neighbours(self.index[keep], self.count[keep], self.next_index[keep], self.radius[keep])

    def taper_sq(self, positions: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """(Q,) squared distance from x at which a neighbour's weight is zero (differentiable in x)."""
        nxt = self.next_index.to(x.device)
        d2 = (positions[nxt.clamp(min=0)] - x).pow(2).sum(-1)
        return torch.where(nxt >= 0, d2, self.radius.to(x.device, x.dtype).pow(2))


def weighted_rows(features: torch.Tensor, index: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """sum_k weights[q, k] * features[index[q, k]] for each q: torch's fused embedding_bag, three times faster
    forward + backward than gathering the (Q, K, C) rows (differentiable in ``features`` and ``weights``)."""
    return torch.nn.functional.embedding_bag(index, features, per_sample_weights=weights, mode='sum')


def inverse_square_weights(neighbour_pos: torch.Tensor, x: torch.Tensor, present: torch.Tensor,
                           taper_sq: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """Point-SLAM's interpolation weights 1/d^2 over the present neighbours, less 1/taper^2 (the (K+1)-th
    point's or the radius's), normalised per query. Untapered, a point entering the K nearest or the radius
    enters with its full weight: the features jump and the rendered depth is rough at the point spacing,
    which stalls the pose solvers (docs/deviations.md 34)."""
    w = 1.0 / ((neighbour_pos - x[:, None, :]).pow(2).sum(-1) + eps) - 1.0 / (taper_sq[:, None] + eps)
    w = w.clamp(min=0) * present
    return w / w.sum(1, keepdim=True).clamp(min=1e-12)


class NeuralPointCloud:
    def __init__(self, feature_dim: int = 32, device: str = 'cpu', init_std: float = 0.1, seed: int = 0):
        self.device = torch.device(device)
        self.feature_dim, self.init_std = feature_dim, init_std
        self.positions = np.zeros((0, 3), np.float32)
        self.f_geo = torch.zeros((0, feature_dim), device=self.device)
        self.f_col = torch.zeros((0, feature_dim), device=self.device)
        self.r_query = np.zeros(0, np.float32)           # per point, from the pixel it was added at
        self._gen = torch.Generator().manual_seed(seed)
        self._tree: cKDTree | None = None
        self._positions_t: torch.Tensor | None = None

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def tree(self) -> cKDTree:
        if self._tree is None or self._tree.n != len(self.positions):
            self._tree = cKDTree(self.positions) if len(self.positions) else None
        return self._tree

    @property
    def positions_t(self) -> torch.Tensor:
        """The positions on the cloud's device, copied once per change rather than on every interpolation."""
        if self._positions_t is None or len(self._positions_t) != len(self.positions):
            self._positions_t = torch.from_numpy(self.positions).to(self.device)
        return self._positions_t

    def add(self, positions: np.ndarray, r_query: np.ndarray, f_geo: torch.Tensor | None = None,
            f_col: torch.Tensor | None = None) -> np.ndarray:
        """Append points (features N(0, init_std) unless given); returns their indices."""
        n = len(positions)
        start = len(self.positions)
        self.positions = np.concatenate([self.positions, positions.astype(np.float32)])
        self.r_query = np.concatenate([self.r_query, np.broadcast_to(r_query, (n,)).astype(np.float32)])
        new_g = f_geo if f_geo is not None else torch.randn(n, self.feature_dim, generator=self._gen) * self.init_std
        new_c = f_col if f_col is not None else torch.randn(n, self.feature_dim, generator=self._gen) * self.init_std
        self.f_geo = torch.cat([self.f_geo, new_g.to(self.device)])
        self.f_col = torch.cat([self.f_col, new_c.to(self.device)])
        self._tree = None
        return np.arange(start, start + n)

    def has_point_within(self, x: np.ndarray, radius: np.ndarray) -> np.ndarray:
        """For each location, whether an existing point lies within its radius."""
        if len(self) == 0:
            return np.zeros(len(x), bool)
        d, _ = self.tree.query(x, k=1, distance_upper_bound=float(np.max(radius)), workers=search_workers())
        return d <= radius

    def neighbours(self, x: np.ndarray, radius: np.ndarray | float, k: int = 8) -> Neighbours:
        """K nearest points within ``radius`` (scalar or per query) of each query position."""
        q = len(x)
        radius = np.broadcast_to(np.asarray(radius, np.float32), (q,))
        if len(self) == 0:
            return Neighbours(torch.full((q, k), -1, dtype=torch.long), torch.zeros(q, dtype=torch.long),
                              torch.full((q,), -1, dtype=torch.long), torch.from_numpy(radius.copy()))
        d, idx = self.tree.query(x, k=k + 1, distance_upper_bound=float(radius.max()), workers=search_workers())
        inside = d <= radius[:, None]
        idx = torch.from_numpy(np.where(inside, idx, -1)).long()
        return Neighbours(idx[:, :k], torch.from_numpy(inside[:, :k].sum(1)).long(), idx[:, k],
                          torch.from_numpy(radius.copy()))

    def interpolate(self, x: torch.Tensor, nb: Neighbours, features: torch.Tensor):
        """Inverse-squared-distance weighted features at x (Q,3); differentiable in x and in ``features``."""
        idx = nb.index.to(x.device)
        safe = idx.clamp(min=0)
        positions = self.positions_t.to(x.device)
        w = inverse_square_weights(positions[safe], x, idx >= 0, nb.taper_sq(positions, x))
        return weighted_rows(features, safe, w)

    def state(self) -> dict[str, np.ndarray]:
        """Plain typed arrays (for safetensors / npz and PointCloud2), never pickles."""
        return {'positions': self.positions, 'r_query': self.r_query,
                'f_geo': self.f_geo.detach().cpu().numpy(), 'f_col': self.f_col.detach().cpu().numpy()}

    @staticmethod
    def from_state(state: dict, device: str = 'cpu') -> 'NeuralPointCloud':
        pc = NeuralPointCloud(state['f_geo'].shape[1], device)
        pc.add(np.asarray(state['positions']), np.asarray(state['r_query']),
               torch.as_tensor(np.asarray(state['f_geo'])), torch.as_tensor(np.asarray(state['f_col'])))
        return pc
