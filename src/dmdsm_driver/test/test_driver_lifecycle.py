"""driver_node as a managed (lifecycle) node: a process reading the virtual device over a
REAL pty, driven through its ``~/change_state`` / ``~/get_state`` services as a lifecycle
manager would.

``autostart:=false``: unconfigured, nothing read; configure: still not reading; activate:
pulses flow; deactivate: the port is closed and every pulse read is published, then nothing
more; activate again: pulses flow again (those fired while the port was closed are
counted as missed while stopped, not as a gap); cleanup, shutdown. The default
(``autostart`` true) is active at once.
"""

from __future__ import annotations

import time
from pathlib import Path

from test_driver_node import driver_values, setup_graph, start_device, stop_cleanly

from dmdsm_common.testing import Graph


def _clients(g: Graph) -> tuple:
    from lifecycle_msgs.srv import ChangeState, GetState

    return (g.node.create_client(ChangeState, '/driver_node/change_state'),
            g.node.create_client(GetState, '/driver_node/get_state'))


def _state(g: Graph, get_state) -> str:
    from lifecycle_msgs.srv import GetState

    return g.call(get_state, GetState.Request(), processes=[g.processes[0]]
                  ).current_state.label


def _change(g: Graph, change_state, transition: int) -> bool:
    """ChangeState, watching the driver (the first process) only: the device may have ended."""
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    return g.call(change_state, ChangeState.Request(transition=Transition(id=transition)),
                  processes=[g.processes[0]]).success


def _all_arrived(diag, raw, driver, hold: float = 1.5,
                 timeout: float = 30.0) -> int:
    """The number collected once it equals the driver's ``published`` counter and both stay
    so for ``hold`` seconds (longer than a /diagnostics period)."""
    end = time.monotonic() + timeout
    since = None
    while time.monotonic() < end:
        driver.check_alive()
        pub = (driver_values(diag) or {}).get('published')
        if pub is not None and int(pub) == len(raw):
            since = since or time.monotonic()
            if time.monotonic() - since >= hold:
                return len(raw)
        else:
            since = None
        time.sleep(0.05)
    raise AssertionError(f'{len(raw)} received, driver says {pub} published after {timeout} s')


def test_managed_driver_reads_only_while_active_and_publishes_what_it_read(tmp_path: Path):
    from lifecycle_msgs.msg import Transition

    n_frames = 2000  # 10 s at 200/s: still firing when the test re-activates
    with Graph() as g:
        driver, raw, diag, link = setup_graph(g, tmp_path, autostart=False)
        change, get = _clients(g)
        assert _state(g, get) == 'unconfigured'
        assert driver_values(diag)['lifecycle'] == 'unconfigured'
        dev = start_device(g, tmp_path, link, '--count', str(n_frames), '--rate', '200')
        # a transition the state machine does not have from here is refused, nothing changes
        assert not _change(g, change, Transition.TRANSITION_ACTIVATE)
        assert _state(g, get) == 'unconfigured'
        assert _change(g, change, Transition.TRANSITION_CONFIGURE)
        assert _state(g, get) == 'inactive'
        time.sleep(0.5)
        assert len(raw) == 0  # configured, not reading: the device still waits for a reader
        assert dev.alive

        assert _change(g, change, Transition.TRANSITION_ACTIVATE)
        assert _state(g, get) == 'active'
        g.wait_for_count(raw, 200, timeout=30, processes=[driver, dev])
        assert _change(g, change, Transition.TRANSITION_DEACTIVATE)
        n1 = _all_arrived(diag, raw, driver)
        first = [m.seq for m in raw.snapshot()]
        # everything read up to the deactivation was published, in order, nothing skipped
        assert first == list(range(n1))
        g.wait_until(lambda: (driver_values(diag) or {}).get('lifecycle') == 'inactive', 10,
                     'diagnostics: inactive', processes=[driver])
        vals = driver_values(diag)
        assert vals['serial.connected'] == 'False' and vals['published'] == str(n1)
        time.sleep(0.5)
        assert len(raw) == n1  # the port is closed: nothing more
        assert n1 < n_frames - 100  # ...while the device is still firing

        assert _change(g, change, Transition.TRANSITION_ACTIVATE)
        assert dev.wait_exit(30) == 0
        total = _all_arrived(diag, raw, driver)
        seqs = [m.seq for m in raw.snapshot()]
        assert total > n1 + 10  # reading again
        assert all(b > a for a, b in zip(seqs, seqs[1:]))  # in order, no duplicates
        assert seqs[n1] > n1  # what fired while the port was closed is missing...
        vals = driver_values(diag)
        # ...and counted as missed while stopped, not as a gap (nobody was reading)
        assert int(vals['serial.missed_stopped']) == seqs[n1] - n1
        assert vals['serial.gaps'] == '0' and vals['serial.lost'] == '0'
        assert total + int(vals['serial.missed_stopped']) == seqs[-1] + 1
        assert vals.get('lifecycle_errors', '0') == '0'

        assert _change(g, change, Transition.TRANSITION_DEACTIVATE)
        assert _change(g, change, Transition.TRANSITION_CLEANUP)
        assert _state(g, get) == 'unconfigured'
        assert _change(g, change, Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
        assert _state(g, get) == 'finalized'
        assert driver.alive  # a finalized node waits for its process to be ended
        stop_cleanly(driver)


def test_autostart_is_active_at_once_and_deactivates_on_request(tmp_path: Path):
    from lifecycle_msgs.msg import Transition

    with Graph() as g:
        driver, raw, diag, link = setup_graph(g, tmp_path)
        change, get = _clients(g)
        assert _state(g, get) == 'active'
        assert driver_values(diag)['lifecycle'] == 'active'
        dev = start_device(g, tmp_path, link, '--count', '300', '--rate', '300')
        assert dev.wait_exit(30) == 0
        g.wait_for_count(raw, 300, timeout=30, processes=[driver])
        assert [m.seq for m in raw.snapshot()] == list(range(300))
        assert _change(g, change, Transition.TRANSITION_DEACTIVATE)
        assert _state(g, get) == 'inactive'
        stop_cleanly(driver)
