"""Start a command as from a terminal's foreground: SIGINT and SIGTERM at their defaults and unblocked.

A child inherits ignored signals and the signal mask of the process that starts it (a test worker whose
earlier tests ran rclpy, Dask or multiprocessing); a shell's foreground job never has them."""

import signal

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def foreground() -> None:
    """``preexec_fn`` for subprocess.Popen."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    for s in STOP_SIGNALS:
        signal.signal(s, signal.SIG_DFL)
