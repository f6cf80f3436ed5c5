"""Start-up and shutdown shared by every Loopy node process."""
from __future__ import annotations

import ctypes
import difflib
import os
import signal
import sys
import time
from typing import Callable

from .process_env import apply_ros_environment


class _Stop(Exception):
    pass


DRAIN_LIMIT_S = 60.0        # a stop services what DDS already delivered for at most this long
DRAIN_QUIET_S = 0.05        # and ends once nothing was ready for this long


def drain(executor, limit_s: float = DRAIN_LIMIT_S) -> None:
    """Run the callbacks of what has already arrived, so that a stop loses no frame the node was sent (a live
    loop closer stopped at the end of a replay was still integrating frames the tracker had tracked)."""
    from rclpy.executors import TimeoutException
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        try:
            handler, _, _ = executor.wait_for_ready_callbacks(timeout_sec=DRAIN_QUIET_S)
        except TimeoutException:
            break
        handler()
        handler.result()


M_ARENA_MAX = -8          # glibc's mallopt parameter
MALLOC_ARENAS = 2


def limit_malloc_arenas() -> None:
    """At most MALLOC_ARENAS glibc heaps for the process (unless MALLOC_ARENA_MAX is set): glibc gives threads
    their own heap when another is busy, up to 8 per core, and memory freed in one heap is not reused by another
    (the mapper's finalize runs on a thread of its own). README command (1): peak RSS mapper 1488 -> 1299 MB,
    tracker 1154 -> 1087 MB, loop closer 816 -> 741 MB, at the same speed (docs/deviations.md 43). Set here,
    after the imports, rather than by the environment, so that a node started by hand gets it too (the
    environment variable on the launcher gave the mapper 1243 MB). A no-op where the C library has no mallopt."""
    if 'MALLOC_ARENA_MAX' in os.environ:
        return
    try:
        ctypes.CDLL(None).mallopt(M_ARENA_MAX, MALLOC_ARENAS)
    except (OSError, AttributeError):
        pass


def run_node(make_node: Callable[[], object], args=None) -> int:
    """Set the DDS environment, spin the node until SIGINT/SIGTERM or its own end, then let it save.

    A node may define ``run(spin_once)`` (its own main loop, given a function that services callbacks for
    up to t seconds), ``done`` (a bool; default spinning stops when it turns true) and ``finish()`` (called
    once on the way out while the context is still valid, so it can still log and publish: save what it
    holds, join worker threads). Signals only raise a flag, so a node is never torn down mid-callback; a
    signal first runs the callbacks of what has already arrived (``drain``).
    """
    limit_malloc_arenas()
    apply_ros_environment()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = {'requested': False}

    def on_signal(signum, frame):
        stop['requested'] = True
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    rc = 0
    try:
        node = make_node()
        executor = SingleThreadedExecutor()
        executor.add_node(node)

        def spin_once(t: float) -> None:
            if stop['requested'] or not rclpy.ok():
                raise _Stop()
            executor.spin_once(timeout_sec=t)
        if hasattr(node, 'run'):
            node.run(spin_once)
        while not getattr(node, 'done', False):
            spin_once(0.1)
    except _Stop:
        if rclpy.ok():
            try:
                drain(executor)
            except Exception as exc:  # a callback that fails on the way out must not cost the save
                print(f'[loopy] while draining on stop: {type(exc).__name__}: {exc}', file=sys.stderr)
    except Exception as exc:  # a node that cannot start or run says why and exits non-zero
        print(f'[loopy] fatal: {type(exc).__name__}: {exc}', file=sys.stderr)
        rc = 1
    finally:
        if node is not None:
            finish = getattr(node, 'finish', None)
            if finish is not None:
                finish()
            node.destroy_node()
        rclpy.try_shutdown()
    return rc


def parameters_dict(node) -> dict:
    """Every parameter the node holds (declared, or from a params file / ``-p``), by name."""
    return {name: p.value for name, p in node.get_parameters_by_prefix('').items()}


# rclpy's own parameters on every node
ROS_PARAMETERS = frozenset({'use_sim_time', 'start_type_description_service'})


def _declared(node) -> set[str]:
    if not hasattr(node, '_loopy_declared'):
        node._loopy_declared = set()
    return node._loopy_declared


def declare(node, name: str, default):
    """The parameter's value as the type of ``default``, declaring it unless a params file / ``-p`` already
    did (nodes that take whole preset files declare their overrides automatically); a value of the wrong
    type is a ValueError naming the parameter."""
    from .presets import coerce
    _declared(node).add(name)
    if not node.has_parameter(name):
        node.declare_parameter(name, default)
    return coerce(name, node.get_parameter(name).value, default)


def reject_unknown_parameters(node) -> None:
    """Refuse to start on a parameter that nothing reads, most likely a typo that would otherwise be
    ignored without a word. Known: what the node declared, the configuration's keys (one preset file
    configures the whole graph, so every node knows all of them) and rclpy's own."""
    from .slam_config import SlamConfig
    known = _declared(node) | SlamConfig.keys() | ROS_PARAMETERS
    unknown = sorted(set(parameters_dict(node)) - known)
    if unknown:
        def hint(name: str) -> str:
            close = difflib.get_close_matches(name, known, 1)
            return f"'{name}'" + (f" (did you mean '{close[0]}'?)" if close else '')
        raise ValueError(f'{node.get_name()}: unknown parameter {", ".join(hint(n) for n in unknown)}; '
                         'docs/interfaces.md lists every node\'s parameters')


def settle_parameters(node, cfg, runtime: dict[str, Callable] | None = None) -> None:
    """The end of a node's start-up: unknown parameters are refused (reject_unknown_parameters); every
    configuration key of ``cfg`` (a SlamConfig) is declared with its value, and every parameter gets a
    descriptor (its type, its description and range: the configuration's for its keys) and is read-only,
    except those in ``runtime``, whose callback applies a new value (returning an error text refuses it)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
    from .parameter_docs import DESCRIPTIONS, RANGES
    reject_unknown_parameters(node)
    runtime = runtime or {}
    given = parameters_dict(node)
    # configuration keys: the effective value, typed as the configuration types it (20 -> 20.0)
    specs = {name: cfg.spec(name) for name in {*cfg.names(), *(set(given) & cfg.keys())}}
    specs.update({name: (value, DESCRIPTIONS.get(name, ''), RANGES.get(name)) for name, value in given.items()
                  if name not in specs and name not in ROS_PARAMETERS and value is not None})
    for name, (value, doc, lo_hi) in specs.items():
        desc = ParameterDescriptor(name=name, read_only=name not in runtime, description=doc)
        if lo_hi is not None and isinstance(value, float):
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo_hi[0]), to_value=float(lo_hi[1]))]
        elif lo_hi is not None and isinstance(value, int) and not isinstance(value, bool):
            desc.integer_range = [IntegerRange(from_value=int(lo_hi[0]), to_value=int(lo_hi[1]), step=0)]
        if node.has_parameter(name):
            node.undeclare_parameter(name)
        node.declare_parameter(name, value, desc)

    def on_set(params) -> SetParametersResult:
        for param in params:
            apply = runtime.get(param.name)
            error = apply(param.value) if apply is not None else None
            if error:
                return SetParametersResult(successful=False, reason=f'{param.name}: {error}')
        return SetParametersResult(successful=True)
    node.add_on_set_parameters_callback(on_set)
