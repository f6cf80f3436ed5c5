"""Preset YAML files (``/**: ros__parameters:``), shared by the nodes, the launcher and the offline runner."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import yaml

NAMES = ('replica', 'tum', 'scannet', 'cpu')


def preset_file(name: str) -> Path:
    """A preset by name, or a path to a YAML params file."""
    p = Path(name)
    if p.suffix in ('.yaml', '.yml') and p.exists():
        return p
    p = Path(str(resources.files('loopy_msgs_py') / 'config' / 'presets' / f'{name}.yaml'))
    if not p.exists():
        raise ValueError(f"unknown preset '{name}' (known: {', '.join(NAMES)}, or a .yaml file)")
    return p


def preset_params(name: str) -> dict:
    data = yaml.safe_load(preset_file(name).read_text()) or {}
    return data.get('/**', {}).get('ros__parameters', {})
