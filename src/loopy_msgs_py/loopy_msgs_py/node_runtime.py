"""Start-up and shutdown shared by every Loopy node process."""
from __future__ import annotations

import signal
import sys
from typing import Callable

from .process_env import apply_ros_environment


class _Stop(Exception):
    pass


def run_node(make_node: Callable[[], object], args=None) -> int:
    """Set the DDS environment, spin the node until SIGINT/SIGTERM or its own end, then let it save.

    A node may define ``run(spin_once)`` (its own main loop, given a function that services callbacks for
    up to t seconds), ``done`` (a bool; default spinning stops when it turns true) and ``finish()`` (called
    once on the way out while the context is still valid, so it can still log and publish: save what it
    holds, join worker threads). Signals only raise a flag, so a node is never torn down mid-callback.
    """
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
        pass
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


def declare(node, name: str, default):
    """The parameter's value, declaring it with ``default`` unless a params file / ``-p`` already did
    (nodes that take whole preset files declare their overrides automatically)."""
    if not node.has_parameter(name):
        node.declare_parameter(name, default)
    return node.get_parameter(name).value
