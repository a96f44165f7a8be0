"""Where progress goes: the ``depthlight_usd`` logger.

Library calls log their progress lines at INFO through this logger, so a
pipeline hook captures them with the standard ``logging`` machinery (a
handler on ``logging.getLogger("depthlight_usd")``) and a script that sets
nothing up stays quiet; the ``depthlight`` command prints them to stdout
(``--quiet`` / ``--log-level``). Every ``log=`` argument takes any callable
of one string instead.
"""

from __future__ import annotations

import logging

LOGGER = logging.getLogger("depthlight_usd")
# a host that set up no logging hears nothing (not Python's last-resort handler on its stderr)
LOGGER.addHandler(logging.NullHandler())


def info(message: str) -> None:
    """The default ``log``: one progress line at INFO on the package logger."""
    LOGGER.info(message)


def warn(log, message: str) -> None:
    """A warning line (``"warning: ..."``): at WARNING on the package logger
    when ``log`` is the default (or the logger's own ``info``, as the
    ``depthlight`` command passes), else to ``log``, so a hook that
    collects the lines through ``log=`` gets its warnings too."""
    if log == info or log == LOGGER.info:
        LOGGER.warning(message)
    else:
        log(message)
