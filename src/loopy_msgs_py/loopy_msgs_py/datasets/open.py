"""Pick the reader from a folder's layout."""
from __future__ import annotations

from pathlib import Path

from .frame import RGBDDataset


def detect_layout(root: str | Path) -> str:
    root = Path(root)
    if (root / 'rgb.txt').exists() and (root / 'depth.txt').exists():
        return 'tum'
    if (root / 'results').is_dir() and any((root / 'results').glob('depth*.png')):
        return 'replica'
    if (root / 'color').is_dir() and (root / 'depth').is_dir():
        return 'scannet'
    raise ValueError(f'{root}: not a TUM, Replica (NICE-SLAM) or ScanNet folder')


def open_dataset(root: str | Path, layout: str | None = None, **kwargs) -> RGBDDataset:
    from .replica import ReplicaDataset
    from .scannet import ScanNetDataset
    from .tum import TUMDataset
    readers = {'tum': TUMDataset, 'replica': ReplicaDataset, 'scannet': ScanNetDataset}
    layout = layout or detect_layout(root)
    if layout not in readers:
        raise ValueError(f"unknown dataset layout '{layout}' ({sorted(readers)})")
    return readers[layout](root, **kwargs)
