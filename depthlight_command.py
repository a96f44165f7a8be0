"""The ``depthlight`` command's launcher, outside the package on purpose.

Importing ``depthlight_usd`` imports numpy, USD and more, which start
threads; an interrupt during that second would be a Python traceback. So
the interrupt signals are blocked here, first, before any of it: every
thread then inherits the block, a signal that arrives meanwhile waits, and
:func:`depthlight_usd.core.interrupts.install` (called by
:func:`depthlight_usd.console.main.entry`) hands it to its watcher thread,
which answers with one line.
"""

import signal
import sys


def entry() -> None:
    signal.pthread_sigmask(signal.SIG_BLOCK, (signal.SIGINT, signal.SIGTERM, signal.SIGHUP))
    from depthlight_usd.console.main import entry as depthlight

    depthlight()


if __name__ == "__main__":
    sys.exit(entry())
