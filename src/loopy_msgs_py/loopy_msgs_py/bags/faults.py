"""Fault bags: one bag per input fault, made from a clean camera bag, for the reliability suite.

Each bag replays the clean frames with one fault injected over a window of frames, and carries a sidecar
``fault.json`` that names the fault, what was done, the source frames it touched (``frames``), and what the
graph is expected to do with them (``outcome``: 'rejected' frames are dropped and counted by reason,
'tracked' frames go on into the trajectory, 'ignored' means a message the graph must not act on, 'lost'
frames lose tracking, which relocalization or a new submap chain recovers). The ATE of
a run on a fault bag is meant to be compared with the clean run's over the frames the fault left alone.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .. import topics
from ..conversions.image import numpy_to_image
from ..conversions.pose import matrix_to_pose_stamped, ns_to_stamp
from ..datasets.frame import Frame
from .bag_io import BagWriter, frame_messages, image_stamps, read_bag_frames

CAMERA_INFO_LATE_S = 3.0
GAP_S = 2.0
BURST_FRAMES, BURST_RATE = 30, 10
HUGE_SIDE = 4096
COVERED_S, COVERED_AT = 2.0, 0.77       # on the bundled bag: frames 231 to 290, back where frame 0 looked
KIDNAP_S, KIDNAP_AT = 2.0, 0.4          # on the bundled bag: frames 120 to 179


@dataclass
class Emit:
    """One camera frame as it goes into the fault bag."""
    stamp_ns: int
    color: object
    depth: object
    info: object | None
    gt: np.ndarray | None


@dataclass
class FaultSpec:
    name: str
    description: str
    outcome: str                       # 'rejected', 'tracked', 'ignored' or 'lost' (see the module docstring)
    reason: str = ''                   # the frames_rejected_by_reason key rejected frames are counted under
    transport: str = 'raw'             # the image_transport a run of the graph on this bag needs
    frames: list[int] = field(default_factory=list)
    extra: bool = False                # the faulty frames are sent besides the clean ones (copies), not instead


def _clean(f: Frame, stamp_ns: int, compressed: bool) -> Emit:
    return Emit(stamp_ns, *frame_messages(f.rgb, f.depth, f.intrinsics, ns_to_stamp(stamp_ns), compressed=compressed),
                f.gt_pose)


@dataclass
class Source:
    """The clean frames, their stamps (ns), their median spacing, and the first faulty frame."""
    frames: list[Frame]
    stamps: list[int]
    dt: int
    at: int

    def clean(self, compressed: bool = False) -> list[Emit]:
        return [_clean(f, s, compressed) for f, s in zip(self.frames, self.stamps)]

    @property
    def window(self) -> list[int]:
        return list(range(self.at, min(self.at + 3, len(self.frames))))


def _corrupt(fmt: str) -> Callable[[Source], tuple[FaultSpec, list[Emit]]]:
    def make(src: Source):
        emits = src.clean(compressed=True)
        for k in src.window:
            msg = emits[k].color if fmt == 'jpeg' else emits[k].depth
            data = bytearray(msg.data)
            half = len(data) // 2
            data[half:] = bytes(len(data) - half)      # the second half of the payload zeroed (a cut transfer)
            msg.data = bytes(data)
        what = 'colour' if fmt == 'jpeg' else 'depth'
        return FaultSpec(f'corrupt_{fmt}', f'{fmt} payload of the {what} image cut in half', 'rejected', 'decode',
                         'compressed', src.window), emits
    return make


def _wrong_encoding(src: Source):
    emits = src.clean()
    for k in src.window:
        emits[k].color.encoding = 'rgb9'
    return FaultSpec('wrong_encoding', "colour encoding string 'rgb9'", 'rejected', 'encoding', frames=src.window), emits


def _resized(src: Source, k: int, make_rgb, make_depth) -> Emit:
    f = src.frames[k]
    return _clean(Frame(k, f.stamp, make_rgb(f.rgb), make_depth(f.depth), f.intrinsics, f.gt_pose), src.stamps[k], False)


def _size_mismatch(src: Source):
    emits = src.clean()
    twice = lambda a: cv2.resize(a, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)  # noqa: E731
    for k in src.window:
        e = _resized(src, k, twice, twice)
        emits[k].color, emits[k].depth = e.color, e.depth
    return FaultSpec('size_mismatch', 'colour and depth at twice the size camera_info gives', 'rejected',
                     'camera_info_size', frames=src.window), emits


def _huge_image(src: Source):
    emits = src.clean()
    k = src.at
    h, w = src.frames[k].depth.shape
    reps = (HUGE_SIDE // h + 1, HUGE_SIDE // w + 1)
    e = _resized(src, k, lambda a: np.tile(a, (*reps, 1))[:HUGE_SIDE, :HUGE_SIDE],
                 lambda a: np.tile(a, reps)[:HUGE_SIDE, :HUGE_SIDE])
    emits[k].color, emits[k].depth = e.color, e.depth
    return FaultSpec('huge_image', f'one {HUGE_SIDE}x{HUGE_SIDE} frame', 'rejected', 'camera_info_size',
                     frames=[k]), emits


def _bad_depth(kind: str) -> Callable[[Source], tuple[FaultSpec, list[Emit]]]:
    values = {'nan': lambda d: np.full_like(d, np.nan), 'inf': lambda d: np.full_like(d, np.inf),
              'negative': lambda d: -np.abs(d) - 0.5, 'zero': np.zeros_like}[kind]

    def make(src: Source):
        emits = src.clean()
        for k in src.window:
            emits[k].depth = numpy_to_image(values(src.frames[k].depth).astype(np.float32), '32FC1',
                                            ns_to_stamp(src.stamps[k]), topics.CAMERA_OPTICAL_FRAME)
        return FaultSpec(f'depth_{kind}', f'every depth pixel {kind} (32FC1)', 'rejected', 'no_valid_depth',
                         frames=src.window), emits
    return make


def _camera_info_late(src: Source):
    emits = src.clean()
    late_ns = min(CAMERA_INFO_LATE_S * 1e9, src.stamps[-1] - src.stamps[0] - 1e9)   # 1 s left in a short bag
    late = [k for k, s in enumerate(src.stamps) if s - src.stamps[0] < late_ns]
    for k in late:
        emits[k].info = None
    return FaultSpec('camera_info_late', f'no camera_info for the first {late_ns * 1e-9:.3g} s', 'tracked',
                     frames=late), emits


def _camera_info_change(src: Source):
    emits = src.clean()
    changed = list(range(src.at, len(emits)))
    for k in changed:
        emits[k].info.k = list(np.asarray(emits[k].info.k) * [1.2, 1, 1, 1, 1.2, 1, 1, 1, 1])
        emits[k].info.p = list(np.asarray(emits[k].info.p) * [1.2, 1, 1, 1, 1, 1.2, 1, 1, 1, 1, 1, 1])
    return FaultSpec('camera_info_change', 'camera_info focal length x1.2 from the fault frame on (the images do '
                     'not change)', 'ignored', frames=changed), emits


def _duplicate_stamps(src: Source):
    emits = src.clean()
    dup = [_clean(src.frames[k], src.stamps[k], False) for k in src.window]
    for e in dup:
        e.gt = None
    last = src.window[-1] + 1
    return FaultSpec('duplicate_stamps', 'frames sent twice with the same stamp', 'rejected', 'stamp_not_newer',
                     frames=src.window, extra=True), emits[:last] + dup + emits[last:]


def _out_of_order(src: Source):
    emits = src.clean()
    a = src.at
    emits[a], emits[a + 1] = emits[a + 1], emits[a]
    return FaultSpec('out_of_order', 'two frames sent in swapped order (the earlier stamp second)', 'rejected',
                     'stamp_not_newer', frames=[a]), emits


def _stamp_jump_back(src: Source):
    replay = list(range(min(30, len(src.frames))))
    again = [_clean(src.frames[k], src.stamps[k], False) for k in replay]
    for e in again:
        e.gt = None
    return FaultSpec('stamp_jump_back', f'after the last frame the first {len(replay)} frames again, with their '
                     'stamps (a bag played in a loop)', 'rejected', 'stamp_not_newer', frames=replay, extra=True), \
        src.clean() + again


def _gap(src: Source):
    shifted = [s + (int(GAP_S * 1e9) if k >= src.at else 0) for k, s in enumerate(src.stamps)]
    return FaultSpec('gap_2s', f'stamps jump {GAP_S:g} s forward at the fault frame (a stalled driver; the '
                     'images go on)', 'tracked', frames=[src.at]), \
        [_clean(f, s, False) for f, s in zip(src.frames, shifted)]


def _burst(src: Source):
    burst = set(range(src.at, min(src.at + BURST_FRAMES, len(src.frames))))
    shifted, s = [], src.stamps[0]
    for k in range(len(src.frames)):
        if k:
            s += src.dt // BURST_RATE if k in burst else src.dt
        shifted.append(s)
    return FaultSpec('burst_10x', f'{len(burst)} frames at {BURST_RATE}x the rate', 'tracked',
                     frames=sorted(burst)), [_clean(f, s, False) for f, s in zip(src.frames, shifted)]


def _none(compressed: bool) -> Callable[[Source], tuple[FaultSpec, list[Emit]]]:
    def make(src: Source):
        return FaultSpec('clean' + ('_compressed' if compressed else ''), 'the same frames without a fault: the '
                         'reference for the faults of the same image_transport', 'tracked',
                         transport='compressed' if compressed else 'raw'), src.clean(compressed)
    return make


REFERENCES = {'clean': _none(False), 'clean_compressed': _none(True)}


def _covered(src: Source):
    """The lens covered for 2 s late in the sequence: black colour and zero depth in place of those frames,
    after which the camera shows a place mapped long before (the bundled bag closes its loop there)."""
    n = round(COVERED_S * 1e9 / src.dt)
    at = min(round(len(src.frames) * COVERED_AT), len(src.frames) - n - 1)
    emits = src.clean()
    window = list(range(at, at + n))
    for k in window:
        f = src.frames[k]
        color, depth, _ = frame_messages(np.zeros_like(f.rgb), np.zeros_like(f.depth), f.intrinsics,
                                         ns_to_stamp(src.stamps[k]))
        emits[k] = Emit(src.stamps[k], color, depth, emits[k].info, emits[k].gt)
    return FaultSpec('covered', f'{COVERED_S:g} s of black colour and zero depth (the lens covered), then the '
                     'camera back at a place already mapped', 'lost', 'no_valid_depth', frames=window), emits


def _kidnap(src: Source):
    """2 s of frames cut out: the camera reappears elsewhere, at a place not mapped before."""
    n = round(KIDNAP_S * 1e9 / src.dt)
    at = round(len(src.frames) * KIDNAP_AT)
    window = list(range(at, min(at + n, len(src.frames) - 1)))
    cut = set(window)
    emits = [e for k, e in enumerate(src.clean()) if k not in cut]
    return FaultSpec('kidnap', f'{len(window)} frames ({KIDNAP_S:g} s) cut out: the camera reappears elsewhere',
                     'lost', frames=window), emits


# tracking loss and relocalization, written only when named: the fault suite's 1 cm ATE rule does not hold
LOSSES = {'covered': _covered, 'kidnap': _kidnap}


FAULTS: dict[str, Callable[[Source], tuple[FaultSpec, list[Emit]]]] = {
    'corrupt_jpeg': _corrupt('jpeg'), 'corrupt_png': _corrupt('png'), 'wrong_encoding': _wrong_encoding,
    'size_mismatch': _size_mismatch, 'depth_nan': _bad_depth('nan'), 'depth_inf': _bad_depth('inf'),
    'depth_negative': _bad_depth('negative'), 'depth_zero': _bad_depth('zero'),
    'camera_info_late': _camera_info_late, 'camera_info_change': _camera_info_change,
    'duplicate_stamps': _duplicate_stamps, 'out_of_order': _out_of_order, 'stamp_jump_back': _stamp_jump_back,
    'gap_2s': _gap, 'burst_10x': _burst, 'huge_image': _huge_image}


def write_fault_bags(source: str | Path, out_dir: str | Path, at: int | None = None,
                     only: list[str] | None = None, max_frames: int = 0) -> list[Path]:
    """One bag per fault under ``out_dir`` (``out_dir/<fault>/``, its sidecar ``fault.json`` inside), and the
    references ``out_dir/clean/`` and ``out_dir/clean_compressed/`` without one, from the source's first
    ``max_frames`` frames (0: all)."""
    frames, intr = read_bag_frames(source)
    stamps = image_stamps(source)
    if len(stamps) != len(frames):
        raise ValueError(f'{source}: colour images without a depth image of the same stamp')
    if max_frames:
        frames, stamps = frames[:max_frames], stamps[:max_frames]
    if intr is None or len(frames) < 8:
        raise ValueError(f'{source}: need camera_info and at least 8 frames, found {len(frames)}')
    at = len(frames) // 3 if at is None else at
    if not 1 <= at < len(frames) - 3:
        raise ValueError(f'--at must lie in [1, {len(frames) - 4}], got {at}')
    unknown = set(only or ()) - set(FAULTS) - set(REFERENCES) - set(LOSSES)
    if unknown:
        raise ValueError(f'unknown faults {sorted(unknown)}; known: {", ".join([*FAULTS, *LOSSES])}')
    src = Source(frames, stamps, int(np.median(np.diff(stamps))), at)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in {**REFERENCES, **FAULTS, **LOSSES}.items():
        if (only and name not in only) or (name in LOSSES and not only):
            continue
        spec, emits = make(src)
        path = out_dir / name
        color_topic, depth_topic, _ = topics.camera_topics(spec.transport)
        log_ns = -1
        with BagWriter(path, compress=True) as bag:
            for e in emits:
                # bag (log) time follows the stamps where they move forward, and the order of emission where
                # they do not, so that a player replays the faulty stamps in the faulty order
                log_ns = e.stamp_ns if e.stamp_ns > log_ns else log_ns + src.dt
                bag.write(color_topic, e.color, log_ns)
                bag.write(depth_topic, e.depth, log_ns)
                if e.info is not None:
                    bag.write(topics.COLOR_INFO, e.info, log_ns)
                if e.gt is not None:
                    bag.write(topics.GROUND_TRUTH_POSE,
                              matrix_to_pose_stamped(e.gt, ns_to_stamp(e.stamp_ns), topics.MAP_FRAME), log_ns)
        sidecar = {'fault': spec.name, 'description': spec.description, 'outcome': spec.outcome,
                   'reason': spec.reason, 'image_transport': spec.transport, 'source': str(source),
                   'frames': spec.frames, 'extra_frames': spec.extra, 'source_frames': len(frames)}
        (path / 'fault.json').write_text(json.dumps(sidecar, indent=1) + '\n')
        written.append(path)
    return written
