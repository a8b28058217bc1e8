"""Library code changes no process-wide logging state: a logger's level is changed for a block.

A notebook user who set ``logging.getLogger("trackpy").setLevel(logging.INFO)`` keeps that
setting after calling the toolkit; inside the call, the third-party chatter is silenced.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

__all__ = ["logger_level"]


@contextlib.contextmanager
def logger_level(name: str, level: int) -> Iterator[logging.Logger]:
    """Set the level of logger ``name`` inside the block and restore the previous one after.

    Usable as a context manager or as a decorator (a fresh context per call). Handlers and
    ``propagate`` are not touched.

    Parameters
    ----------
    name : str
        Logger name, e.g. ``"trackpy"``.
    level : int
        Level inside the block, e.g. ``logging.WARNING``.

    Examples
    --------
    >>> import logging
    >>> log = logging.getLogger("labframe.example")
    >>> log.setLevel(logging.DEBUG)
    >>> with logger_level("labframe.example", logging.ERROR):
    ...     log.getEffectiveLevel() == logging.ERROR
    True
    >>> log.level == logging.DEBUG
    True
    """
    logger = logging.getLogger(name)
    previous = logger.level
    logger.setLevel(level)
    try:
        yield logger
    finally:
        logger.setLevel(previous)
