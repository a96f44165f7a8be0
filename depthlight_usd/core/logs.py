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


def info(message: str) -> None:
    """The default ``log``: one progress line at INFO on the package logger."""
    LOGGER.info(message)
