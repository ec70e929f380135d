"""until_shutdown: a spin ended by a signal's shutdown is a clean end, however it surfaces."""

from __future__ import annotations

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from dmdsm_common.node import until_shutdown


@pytest.fixture
def context():
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    if ctx.ok():
        rclpy.shutdown(context=ctx)


def test_interrupts_and_external_shutdown_end_quietly(context) -> None:
    for exc in (KeyboardInterrupt, ExternalShutdownException):
        with until_shutdown(context):
            raise exc()


def test_an_rcl_error_while_the_context_is_up_propagates(context) -> None:
    with pytest.raises(_rclpy.RCLError, match='real'), until_shutdown(context):
        raise _rclpy.RCLError('a real failure')


def test_the_executor_building_a_wait_set_on_a_shut_down_context_ends_quietly(context) -> None:
    """What SIGTERM did to a recorder in CI: rclpy's handler shut the context down while the
    executor was about to build its next wait set, which raised "context is not valid"."""
    rclpy.shutdown(context=context)
    reached = False
    with until_shutdown(context):
        _rclpy.WaitSet(0, 0, 0, 0, 0, 0, context.handle)
        reached = True
    assert not reached
    with pytest.raises(ValueError), until_shutdown(context):  # other errors still propagate
        raise ValueError('not a shutdown')
