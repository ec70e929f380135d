"""run_nodes' constructor wrapper: a node whose constructor raises is destroyed before the
error propagates (its handles must not outlive the rclpy context), also when its own
destroy_node cannot cope with a half-built node."""

import gc
import time

import pytest
import rclpy
from rclpy.node import Node

from dmdsm_common.node import _construct


class _Refuses(Node):
    def __init__(self) -> None:
        super().__init__('construct_refuses')
        # a bound-method callback: a reference cycle, so reference counting alone never
        # frees the half-built node (as in driver_node); only the cyclic collector would,
        # at a time of its choosing, possibly after the context is shut down
        self.add_post_set_parameters_callback(self._on_set)
        raise ValueError('bad parameter x')

    def _on_set(self, params) -> None:
        pass


class _RefusesFragile(Node):
    def __init__(self) -> None:
        super().__init__('construct_fragile')
        self.add_post_set_parameters_callback(self.destroy_node)
        raise ValueError('bad parameter y')

    def destroy_node(self) -> None:
        self._worker.join()  # never made: AttributeError on a half-built node
        super().destroy_node()


@pytest.mark.parametrize('cls, name', [(_Refuses, 'construct_refuses'),
                                       (_RefusesFragile, 'construct_fragile')])
def test_half_built_node_is_destroyed(cls, name):
    with rclpy.init():
        watcher = rclpy.create_node('construct_watcher')
        gc.disable()  # the check must not depend on when the cyclic collector runs
        try:
            with pytest.raises(ValueError, match='bad parameter'):
                _construct(cls)
            time.sleep(0.5)
            names = {n for n, _ in watcher.get_node_names_and_namespaces()}
            assert name not in names
        finally:
            gc.enable()
            watcher.destroy_node()


def test_without_the_wrapper_the_half_built_node_lingers():
    """The reason for the wrapper, shown: constructed directly, the node stays alive."""
    with rclpy.init():
        watcher = rclpy.create_node('construct_watcher')
        gc.disable()
        try:
            with pytest.raises(ValueError):
                _Refuses()
            time.sleep(0.5)
            names = {n for n, _ in watcher.get_node_names_and_namespaces()}
            assert 'construct_refuses' in names
        finally:
            gc.enable()
            gc.collect()
            watcher.destroy_node()


def test_plain_callable_factory_is_called():
    assert _construct(lambda: 42) == 42
