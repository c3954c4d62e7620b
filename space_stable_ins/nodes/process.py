"""A node's process: ``--help``, rclpy init with the package's own SIGINT/SIGTERM handling, the exit
status and one-line errors (never a traceback; ``SSINS_DEBUG=1`` shows it).

Exit status (docs/nodes.md): 0 normal end, 1 runtime error, 2 parameter error, 3 ran to the end
but some input samples were missing and filled, 128 + the signal after SIGINT (130) or SIGTERM (143).
"""

from __future__ import annotations

import gc
import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

from ..core import scenario as scenario_mod
from . import params as params_mod

EXIT_OK, EXIT_RUNTIME_ERROR, EXIT_PARAMETER_ERROR, EXIT_INCOMPLETE = 0, 1, 2, 3


NodeParameterError = params_mod.NodeParameterError       # exit status 2


class NodeRuntimeError(RuntimeError):
    """A node cannot go on (e.g. a consumer never appeared); :func:`run_node` exits with status 1."""


class Stopped(Exception):
    """SIGINT/SIGTERM arrived; raised by ``Spinner.check_stop`` in a node's own loop."""


class Finished(Exception):
    """The node is done (its input stream ended): :func:`run_node` exits with ``status``."""

    def __init__(self, status: int = 0) -> None:
        super().__init__(status)
        self.status = status


class _Stop:
    """The signal that asked this process to stop (our handlers; rclpy's are not installed)."""

    signum: int | None = None
    args: list[str] = []    # noqa: RUF012 - the process's arguments, one list per process

    @classmethod
    def handler(cls, signum: int, _frame: object) -> None:
        if cls.signum is None:
            cls.signum = signum


def stop_requested() -> bool:
    return _Stop.signum is not None


def stop_signal_name() -> str | None:
    """'SIGINT' / 'SIGTERM' once a stop signal came, else None."""
    return signal.Signals(_Stop.signum).name if _Stop.signum is not None else None


def process_args() -> list[str]:
    """The arguments :func:`run_node` was given (``--ros-args`` included)."""
    return list(_Stop.args)


def wants_help(args: Sequence[str]) -> bool:
    """``-h`` / ``--help`` before any ``--ros-args`` (as ``ros2 run pkg node --help`` passes it)."""
    for a in list(args)[1:]:
        if a == "--ros-args":
            return False
        if a in ("-h", "--help"):
            return True
    return False


def run_node(factory: Callable[[], Any], args: Sequence[str] | None = None, name: str = "ssins",
             params: Sequence[params_mod.Param] = (), doc: str = "") -> int:
    """Common ``main``: ``--help``, init, build the node, run or spin it, clean shutdown; the exit status.

    ``factory()`` builds the node; a node with a ``run()`` method runs its own loop (its return
    value is the exit status), others are spun.  A node may define ``on_shutdown()`` (final
    diagnostics, files), called before it is destroyed, also after SIGINT/SIGTERM (the context is
    still up then); if it returns a string, that is what failed (logged, exit status 1).  ``params``
    and ``doc`` are what ``--help`` prints.
    """
    args = list(sys.argv if args is None else args)
    if wants_help(args):
        print(params_mod.format_help(name, doc, params))
        return EXIT_OK
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.signals import SignalHandlerOptions

    from .spinner import Spinner

    _Stop.args = args
    unknown = params_mod.unknown_given(name, params, args) if params else []
    if unknown:         # before anything starts, or a consumer would first wait for its stream
        print(f"[ERROR] [{name}]: parameter error: unknown parameter{'s' if len(unknown) > 1 else ''} {unknown} "
              f"for {name}; it declares: {', '.join(sorted(p.name for p in params))}", file=sys.stderr, flush=True)
        return EXIT_PARAMETER_ERROR
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _Stop.handler)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:        # noqa: BLE001 - RCLError: a bad --ros-args / --params-file
        print(f"{name}: error: bad ROS arguments: {_first_line(exc)}", file=sys.stderr, flush=True)
        return EXIT_PARAMETER_ERROR
    node = None
    status = EXIT_OK
    try:
        if stop_requested():
            raise Stopped()
        node = factory()
        params_mod.check_unknown_parameters(node, args)
        gc.freeze()         # the imports' and the set-up's objects: never scanned again by the collector
        if hasattr(node, "run"):
            status = node.run() or EXIT_OK
        else:
            Spinner(node).spin()
    except (scenario_mod.ScenarioError, params_mod.NodeParameterError, ParameterException) as exc:
        _logger(node, name).error(f"parameter error: {exc}")
        status = EXIT_PARAMETER_ERROR
    except NodeRuntimeError as exc:
        _logger(node, name).error(str(exc))
        status = EXIT_RUNTIME_ERROR
    except Finished as exc:
        status = exc.status
    except (Stopped, KeyboardInterrupt):
        pass
    except Exception as exc:        # one line for the user; SSINS_DEBUG=1 shows the traceback
        if os.environ.get("SSINS_DEBUG"):
            raise
        _logger(node, name).error(f"internal error: {type(exc).__name__}: {exc} (SSINS_DEBUG=1 for details)")
        status = EXIT_RUNTIME_ERROR
    finally:
        if node is not None:
            problem = None
            try:
                if hasattr(node, "on_shutdown"):
                    problem = node.on_shutdown()        # a string: what failed (a file not written)
            except Exception as exc:           # noqa: BLE001 - best effort at shutdown
                _logger(node, name).warning(f"at shutdown: {type(exc).__name__}: {exc}")
            if isinstance(problem, str) and problem:
                _logger(node, name).error(problem)
                status = EXIT_RUNTIME_ERROR
                _Stop.signum = None                     # the failure, not the signal, is the exit status
            node.destroy_node()
        rclpy.try_shutdown()
    if _Stop.signum is not None:
        return 128 + _Stop.signum
    return status


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _logger(node: Any, name: str) -> Any:
    import rclpy.logging
    return node.get_logger() if node is not None else rclpy.logging.get_logger(name)
