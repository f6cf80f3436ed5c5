"""A DBoW2-style vocabulary of binary ORB descriptors: a k-ary tree from hierarchical k-medians, TF-IDF
word weights and the L1 score of Galvez-Lopez and Tardos (2012).

Hand-written because nothing installable here provides it: no DBoW2/DBoW3 binding installs from PyPI and
OpenCV 5 dropped its BOW classes (../shared/notes/toolchain.md). Vocabularies are stored as npz arrays;
DBoW2 text vocabularies (ORB-SLAM's ORBvoc.txt) load too.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

DESC_BYTES = 32
_POPCOUNT = np.array([bin(i).count('1') for i in range(256)], np.uint8)
DEFAULT_VOCABULARY = Path(__file__).with_name('data') / 'orb_vocabulary.npz'


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 32) x (M, 32) uint8 -> (N, M) bit distances."""
    return _POPCOUNT[np.bitwise_xor(a[:, None, :], b[None, :, :])].sum(-1, dtype=np.int32)


def bit_median(desc: np.ndarray) -> np.ndarray:
    """The binary 'mean' of DBoW2's k-medians: each bit set where at least half the descriptors set it."""
    bits = np.unpackbits(desc, axis=1)
    return np.packbits(bits.mean(0) >= 0.5).astype(np.uint8)


def _kmedians(desc: np.ndarray, k: int, rng: np.random.Generator, iters: int = 10) -> list[np.ndarray]:
    """k-means++ seeding on Hamming distance, then k-medians; returns the member indices per cluster."""
    centres = [desc[rng.integers(len(desc))]]
    d = hamming(desc, centres[0][None])[:, 0].astype(np.float64)
    for _ in range(1, k):
        p = d ** 2
        if p.sum() == 0:
            break
        centres.append(desc[rng.choice(len(desc), p=p / p.sum())])
        d = np.minimum(d, hamming(desc, centres[-1][None])[:, 0])
    centres = np.array(centres)
    assign = None
    for _ in range(iters):
        new = hamming(desc, centres).argmin(1)
        if assign is not None and np.array_equal(new, assign):
            break
        assign = new
        centres = np.array([bit_median(desc[assign == c]) if np.any(assign == c) else centres[c]
                            for c in range(len(centres))])
    return [np.flatnonzero(assign == c) for c in range(len(centres)) if np.any(assign == c)]


class Vocabulary:
    """Tree nodes 0..N-1 (0 = root): descriptors, parents, children (-1 padded); words are the leaves."""

    def __init__(self, k: int, depth: int, descriptors: np.ndarray, parents: np.ndarray, weights: np.ndarray):
        self.k, self.depth = int(k), int(depth)
        self.descriptors = np.asarray(descriptors, np.uint8)
        self.parents = np.asarray(parents, np.int64)
        self.weights = np.asarray(weights, np.float64)           # IDF per node (used at leaves)
        n = len(self.parents)
        self.children = np.full((n, self.k), -1, np.int64)
        fill = np.zeros(n, np.int64)
        for node in range(1, n):
            p = self.parents[node]
            if fill[p] >= self.k:
                raise ValueError(f'node {p} has more than k={self.k} children')
            self.children[p, fill[p]] = node
            fill[p] += 1
        self.is_leaf = fill == 0
        self.is_leaf[0] = n == 1

    @property
    def words(self) -> int:
        return int(self.is_leaf.sum())

    # --- training ----------------------------------------------------------------------------------------
    @staticmethod
    def train(per_image: list[np.ndarray], k: int = 10, depth: int = 3, seed: int = 0) -> 'Vocabulary':
        """Hierarchical k-medians over all descriptors, then IDF = log(N_images / images with the word)."""
        rng = np.random.default_rng(seed)
        desc = np.concatenate(per_image).astype(np.uint8)
        descriptors, parents = [np.zeros(DESC_BYTES, np.uint8)], [-1]
        stack = [(0, np.arange(len(desc)), 0)]
        while stack:
            node, members, level = stack.pop(0)
            if level == depth or len(members) <= k:
                continue
            for cluster in _kmedians(desc[members], k, rng):
                idx = members[cluster]
                descriptors.append(bit_median(desc[idx]))
                parents.append(node)
                stack.append((len(parents) - 1, idx, level + 1))
        voc = Vocabulary(k, depth, np.array(descriptors), np.array(parents), np.zeros(len(parents)))
        seen = np.zeros(len(parents))
        for d in per_image:
            if len(d):
                seen[np.unique(voc.lookup(d))] += 1
        voc.weights = np.where(seen > 0, np.log(len(per_image) / np.maximum(seen, 1)), 0.0)
        return voc

    # --- use ---------------------------------------------------------------------------------------------
    def lookup(self, desc: np.ndarray) -> np.ndarray:
        """The leaf (word node id) of each descriptor, descending to the nearest child at every level."""
        node = np.zeros(len(desc), np.int64)
        while True:
            active = ~self.is_leaf[node]
            if not active.any():
                return node
            kids = self.children[node[active]]                              # (A, k)
            kd = self.descriptors[np.maximum(kids, 0)]                        # (A, k, 32)
            dist = _POPCOUNT[np.bitwise_xor(kd, desc[active][:, None, :])].sum(-1, dtype=np.int32)
            dist[kids < 0] = np.iinfo(np.int32).max
            node[active] = kids[np.arange(len(kids)), dist.argmin(1)]

    def transform(self, desc: np.ndarray) -> dict[int, float]:
        """The L1-normalised TF-IDF bag-of-words vector (sparse: word -> value)."""
        if desc is None or len(desc) == 0:
            return {}
        words, counts = np.unique(self.lookup(np.asarray(desc, np.uint8)), return_counts=True)
        values = counts / counts.sum() * self.weights[words]
        total = values.sum()
        if total <= 0:
            return {}
        return {int(w): float(v / total) for w, v in zip(words, values) if v > 0}

    @staticmethod
    def score(a: dict[int, float], b: dict[int, float]) -> float:
        """DBoW2's L1 score in [0, 1]: 1 - |a - b|_1 / 2 for L1-normalised vectors."""
        if not a or not b:
            return 0.0
        common = a.keys() & b.keys()
        return float(sum(abs(a[w]) + abs(b[w]) - abs(a[w] - b[w]) for w in common) / 2)

    # --- files -------------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        np.savez_compressed(path, k=self.k, depth=self.depth, descriptors=self.descriptors, parents=self.parents,
                            weights=self.weights)

    @staticmethod
    def load(path: str | Path = DEFAULT_VOCABULARY) -> 'Vocabulary':
        """An npz saved by ``save``, or a DBoW2 text vocabulary (ORBvoc.txt)."""
        path = Path(path)
        if path.suffix == '.txt':
            return Vocabulary.load_dbow2_text(path)
        with np.load(path, allow_pickle=False) as z:
            return Vocabulary(int(z['k']), int(z['depth']), z['descriptors'], z['parents'], z['weights'])

    @staticmethod
    def load_dbow2_text(path: str | Path) -> 'Vocabulary':
        """DBoW2 text format: 'k L scoring weighting', then per node 'parent is_leaf d0..d31 weight'."""
        with open(path) as f:
            head = f.readline().split()
            if len(head) < 2:
                raise ValueError(f'{path}: not a DBoW2 text vocabulary (header {head})')
            k, depth = int(head[0]), int(head[1])
            descriptors, parents, weights = [np.zeros(DESC_BYTES, np.uint8)], [-1], [0.0]
            for n, line in enumerate(f, start=2):
                parts = line.split()
                if not parts:
                    continue
                if len(parts) != 3 + DESC_BYTES:
                    raise ValueError(f'{path}:{n}: expected {3 + DESC_BYTES} fields, got {len(parts)}')
                parents.append(int(parts[0]))
                descriptors.append(np.array(parts[2:2 + DESC_BYTES], np.int64).astype(np.uint8))
                weights.append(float(parts[-1]))
        return Vocabulary(k, depth, np.array(descriptors), np.array(parents), np.array(weights))

    def save_dbow2_text(self, path: str | Path) -> None:
        with open(path, 'w') as f:
            f.write(f'{self.k} {self.depth} 0 0\n')        # scoring L1, weighting TF-IDF
            for node in range(1, len(self.parents)):
                desc = ' '.join(str(int(x)) for x in self.descriptors[node])
                f.write(f'{self.parents[node]} {int(self.is_leaf[node])} {desc} {self.weights[node]:.6f}\n')
