"""A looping hand-held-like camera path through the room (returns to its start: a real loop)."""
from __future__ import annotations

import numpy as np


def look_rotation(forward: np.ndarray, up=np.array([0.0, 0.0, 1.0]), roll: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation of an optical-frame camera (z forward, x right, y down)."""
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    c, s = np.cos(roll), np.sin(roll)
    return R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def loop_trajectory(n_frames: int, seed: int = 0, radii=(1.4, 1.0), height: float = 1.4,
                    outward_deg: float = 20.0) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses along one closed loop around the room centre.

    The camera walks an ellipse at uneven speed, bobbing in height, looking ahead and outward at the walls
    with yaw, pitch and roll oscillations, so translations and rotations both vary like a hand-held sequence.
    The last frame lies one step short of the first, so the sequence revisits its start.
    """
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, size=6)
    s = np.arange(n_frames) / n_frames
    phi = 2 * np.pi * (s + 0.025 * np.sin(4 * np.pi * s + ph[0]))
    a, b = radii
    poses = np.zeros((n_frames, 4, 4))
    for i, p in enumerate(phi):
        pos = np.array([a * np.cos(p), b * np.sin(p), height + 0.12 * np.sin(3 * p + ph[1])])
        tangent = np.array([-a * np.sin(p), b * np.cos(p), 0.0])
        tangent /= np.linalg.norm(tangent)
        outward = np.array([np.cos(p), np.sin(p), 0.0])
        yaw_off = np.deg2rad(outward_deg + 15 * np.sin(2 * p + ph[2]))
        fwd = np.cos(yaw_off) * tangent + np.sin(yaw_off) * outward
        pitch = np.deg2rad(-12 + 8 * np.sin(5 * p + ph[3]))
        fwd = np.cos(pitch) * fwd / np.linalg.norm(fwd) + np.array([0, 0, np.sin(pitch)])
        roll = np.deg2rad(5 * np.sin(3 * p + ph[4]))
        poses[i] = np.eye(4)
        poses[i][:3, :3] = look_rotation(fwd, roll=roll)
        poses[i][:3, 3] = pos
    return poses
