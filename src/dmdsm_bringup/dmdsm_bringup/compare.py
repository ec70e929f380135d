"""Live graph vs offline pipeline on the same input: the recorded stage topics of a live run
against :func:`dmdsm_bringup.pipeline.run` on that recording.

Compared field by field (every field of the rows, bit for bit; positions are also reported
as the largest difference in metres): the fused points of every pulse (as a multiset ordered
by seq, so a duplicated or missing pulse shows), the final map and the final contour.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmdsm_common.pointcloud import to_array, xyz
from dmdsm_driver import bag as bagmod

FUSED_TOPIC = '/dmdsm/fusion/points'
CONTOUR_TOPIC = '/dmdsm/fusion/contour'
MAP_TOPIC = '/dmdsm/msm/map'


@dataclass
class Comparison:
    ok: bool
    summary: str
    max_position_diff_m: float
    label_mismatches: int


def _last(reader: bagmod.BagReader, topic: str) -> np.ndarray | None:
    msgs = reader.decoded(topic) if topic in reader.topics else []
    return to_array(msgs[-1]) if msgs else None


def _by_seq(rows: np.ndarray) -> np.ndarray:
    return rows[np.argsort(rows['seq'], kind='stable')] if rows.size else rows


def _diff(name: str, live: np.ndarray, offline: np.ndarray, problems: list[str]) -> float:
    """Append what differs between two row arrays; returns the largest position difference."""
    if live.dtype.names != offline.dtype.names:
        problems.append(f'{name}: fields differ: live {live.dtype.names}, offline '
                        f'{offline.dtype.names}')
        return float('inf')
    if live.shape != offline.shape:
        problems.append(f'{name}: live has {live.size} rows, offline {offline.size}')
        return float('inf')
    fields = [f for f in live.dtype.names
              if live[f].tobytes() != offline[f].astype(live.dtype[f]).tobytes()]
    if fields:
        problems.append(f"{name}: fields {', '.join(fields)} differ")
    return float(np.max(np.abs(xyz(live) - xyz(offline)))) if live.size else 0.0


def compare_live_offline(bag: Path, result: Any, tol_m: float = 1e-9) -> Comparison:
    """Every field of the fused points, final map and final contour; positions within
    ``tol_m`` are reported, any other difference fails."""
    with bagmod.BagReader(bag) as reader:
        clouds = [to_array(m) for m in reader.decoded(FUSED_TOPIC)] \
            if FUSED_TOPIC in reader.topics else []
        live_map = _last(reader, MAP_TOPIC)
        live_contour = _last(reader, CONTOUR_TOPIC)
    problems: list[str] = []
    live_fused = _by_seq(np.concatenate(clouds)) if clouds else result.fused_rows[:0]
    diff = _diff('fused points', live_fused, _by_seq(result.fused_rows), problems)
    mismatches = 0
    if result.map is not None or live_map is not None:
        if live_map is None or result.map is None:
            problems.append('map published by only one of live / offline')
        else:
            diff = max(diff, _diff('map', live_map, result.map.rows, problems))
            if live_map.shape == result.map.rows.shape:
                mismatches = int(np.sum(live_map['label'] != result.map.rows['label']))
    if live_contour is None and result.contour.size:
        problems.append('the live graph published no contour')
    elif live_contour is not None:
        diff = max(diff, _diff('contour', live_contour, result.contour, problems))
    if diff > tol_m:
        problems.append(f'positions differ by up to {diff:.3g} m')
    summary = '; '.join(problems) if problems else (
        f'{live_fused.size} fused points, the final contour and map identical in every field '
        f'(max position diff {diff:.2g} m)')
    return Comparison(not problems, summary, diff, mismatches)
