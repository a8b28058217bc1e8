"""labframe.logs: a logger's level changed for a block only."""

from __future__ import annotations

import logging

import pytest

from labframe.logs import logger_level


def test_level_is_set_inside_and_restored_after_even_on_error():
    log = logging.getLogger("labframe.test.logs")
    log.setLevel(logging.INFO)
    with logger_level("labframe.test.logs", logging.ERROR):
        assert log.level == logging.ERROR
    assert log.level == logging.INFO
    with pytest.raises(RuntimeError), logger_level("labframe.test.logs", logging.ERROR):
        raise RuntimeError
    assert log.level == logging.INFO


def test_as_a_decorator_each_call_restores_and_nesting_unwinds():
    log = logging.getLogger("labframe.test.deco")
    log.setLevel(logging.NOTSET)
    seen = []

    @logger_level("labframe.test.deco", logging.WARNING)
    def f(depth):
        seen.append(log.level)
        if depth:
            f(depth - 1)
        seen.append(log.level)

    f(2)
    f(0)
    assert seen == [logging.WARNING] * 8
    assert log.level == logging.NOTSET
