"""Preset YAML files (``/**: ros__parameters:``), shared by the nodes, the launcher and the offline runner."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import yaml

NAMES = ('replica', 'tum', 'scannet', 'cpu', 'cuda')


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


def coerce(key: str, value, like):
    """``value`` as the type of ``like`` (a configuration default), or a ValueError naming the parameter:
    ROS parameters arrive typed from YAML or ``-p`` (3, 3.0, 'true', ...), and a wrong type must not be
    truncated (3.5 -> 3) or misread ('yes' -> False) in silence."""
    kind = type(like)
    ok = None
    if kind is bool:
        ok = value if isinstance(value, bool) else {'true': True, 'false': False}.get(str(value).lower())
    elif kind is int and not isinstance(value, bool):
        if isinstance(value, int) or (isinstance(value, float) and value.is_integer()):
            ok = int(value)
        elif isinstance(value, str) and value.strip().lstrip('-').isdigit():
            ok = int(value)
    elif kind is float and not isinstance(value, bool):
        try:
            ok = float(value)
        except (TypeError, ValueError):
            ok = None
    elif kind is str and isinstance(value, str):
        ok = value
    elif kind in (list, tuple) and isinstance(value, (list, tuple)):
        ok = kind(value)
    if ok is None:
        raise ValueError(f'parameter {key}: {value!r} is not of type {kind.__name__} (default {like!r})')
    return ok
