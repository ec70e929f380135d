"""Hand the heap memory a drained backlog freed back to the OS (glibc ``malloc_trim``).

Why: a node off the per-pulse path (msm_node, the recorder) queues what its worker has not
handled yet, so a slow stretch of the machine leaves thousands of 16 KB RawScans in its
queue. Once the worker has caught up, CPython frees them, but glibc keeps the pages of a
heap whose top is pinned by a few live objects: the process's RSS stays at the backlog's
high-water mark for the rest of its life (measured in the 10-minute soak: msm_node +113 MB,
the recorder +68 MB after one transient backlog, then flat; docs/performance.md). A leak
and a drained queue then look the same. ``malloc_trim(0)`` returns every free page of every
arena (``madvise(MADV_DONTNEED)`` on the free chunks), so RSS follows what is in use.

Elsewhere than glibc (musl, macOS) the call does not exist: :func:`release_free_memory`
returns False and nothing else changes.

Three more pieces, applied to every dmdsm node process by ``dmdsm_common.node.run_nodes``
and the recorder's and the player's own mains (the last two by
``dmdsm_common.node.process_housekeeping``):

* :func:`use_dynamic_dds_history`: Fast DDS endpoints with DYNAMIC history memory
  (``config/fastdds_profiles.xml``). rmw_fastrtps's default keeps every payload buffer a
  writer's or reader's history ever held, so a backlog's DDS histories (the driver's writer
  holding what a stalled reader has not acknowledged, the reader's own) stayed allocated.
* a trim every ``TRIM_PERIOD_S`` (``dmdsm_common.node.attach_periodic_trim``), for the memory
  no queue of ours sees drain (the DDS histories above, the driver's outbox, freed into
  glibc's heap). A trim triggered by RSS *growth* was tried first and missed exactly this:
  during a long backlog the memory is in use, and once it is freed RSS no longer grows
  (20-minute soak, docs/performance.md, "Tenth session"). A trim costs ~2 ms on a 100 MB heap
  with nothing to return (~13 ms returning 50 MB).
* :func:`freeze_startup_objects` once the nodes are built: what start-up allocated
  (modules, rclpy, the model: 40 000-105 000 objects the cyclic collector tracks) goes to
  the collector's permanent generation, so its full passes no longer walk it. A full pass
  holds the GIL, i.e. stops every thread of the process, the per-pulse ones included:
  12 / 24 / 32 / 48 ms over what importing driver / tof / fusion / msm_node's modules leaves
  on this machine, ~0 ms frozen; during a 30 s run at 1000 pulses/s tof_node made one (66 ms),
  msm_node one (143 ms) (docs/performance.md, "Twelfth session").
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
import os
from collections.abc import Callable
from pathlib import Path

__all__ = ['BacklogTrim', 'DDS_PROFILES', 'TRIM_PERIOD_S', 'freeze_startup_objects',
           'release_free_memory', 'use_dynamic_dds_history']

#: dmdsm's Fast DDS endpoint profiles (DYNAMIC history memory), beside this package
DDS_PROFILES = Path(__file__).resolve().parent.parent / 'config' / 'fastdds_profiles.xml'
#: period [s] of each node process's heap trim (``dmdsm_common.node.attach_periodic_trim``)
TRIM_PERIOD_S = 10.0


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
        fn = libc.malloc_trim
    except (OSError, AttributeError):
        return None
    fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


def release_free_memory() -> bool:
    """``malloc_trim(0)``: return the free heap pages of this process to the OS; returns
    whether any memory was released (False also where the C library lacks the call)."""
    fn = _malloc_trim()
    return bool(fn(0)) if fn is not None else False


def freeze_startup_objects() -> int:
    """Collect once, then move every object the cyclic collector tracks to its permanent
    generation (``gc.freeze``): later passes walk only what was allocated since. Call once,
    when start-up is over. Objects frozen here are never freed by the collector even if they
    later become cyclic garbage, so only long-lived start-up state belongs here. Returns the
    number of frozen objects."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class BacklogTrim:
    """Trims the heap once after each backlog: call :meth:`note` with the queue's length
    whenever the worker has taken from it. After the queue held more than ``threshold``
    items, the first ``note(0)`` calls ``trim`` (default :func:`release_free_memory`) and
    the next trim waits for the next backlog, so a queue that keeps up costs nothing."""

    def __init__(self, threshold: int = 1000,
                 trim: Callable[[], bool] = release_free_memory) -> None:
        if threshold < 1:
            raise ValueError(f'threshold must be >= 1, got {threshold!r}')
        self.threshold, self._trim = int(threshold), trim
        self._armed = False
        self.trims = 0

    def note(self, queued: int) -> bool:
        """Record the queue length; returns True when this call trimmed."""
        if queued > self.threshold:
            self._armed = True
            return False
        if queued == 0 and self._armed:
            self._armed = False
            self._trim()
            self.trims += 1
            return True
        return False


def _profiles_path() -> Path | None:
    if DDS_PROFILES.is_file():  # source tree / symlink install
        return DDS_PROFILES
    try:
        from ament_index_python.packages import get_package_share_directory

        p = Path(get_package_share_directory('dmdsm_common')) / 'config' / DDS_PROFILES.name
    except Exception:  # noqa: BLE001 - not installed as a ROS package
        return None
    return p if p.is_file() else None


def use_dynamic_dds_history(environ: dict[str, str] | None = None) -> bool:
    """Point Fast DDS at dmdsm's endpoint profiles (``FASTDDS_DEFAULT_PROFILES_FILE`` and
    ``RMW_FASTRTPS_USE_QOS_FROM_XML=1``) unless the environment already names a profiles file
    or sets that switch (the user's configuration wins). Call before ``rclpy.init``: Fast DDS
    reads them when it creates the participant. Returns whether it set them."""
    env = os.environ if environ is None else environ
    keys = ('FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE',
            'RMW_FASTRTPS_USE_QOS_FROM_XML')
    if any(env.get(k) for k in keys):
        return False
    path = _profiles_path()
    if path is None:
        return False
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = str(path)
    env['RMW_FASTRTPS_USE_QOS_FROM_XML'] = '1'
    return True
