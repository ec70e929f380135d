"""Live graph vs offline pipeline on the same input: the recorded stage topics of a live run
against :func:`dmdsm_bringup.pipeline.run` on that recording."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dmdsm_common.pointcloud import to_array, xyz
from dmdsm_driver import bag as bagmod

FUSED_TOPIC = '/dmdsm/fusion/points'
MAP_TOPIC = '/dmdsm/msm/map'


@dataclass
class Comparison:
    ok: bool
    summary: str
    max_position_diff_m: float
    label_mismatches: int


def _last(reader: bagmod.BagReader, topic: str) -> Any:
    msgs = reader.decoded(topic) if topic in reader.topics else []
    return msgs[-1] if msgs else None


def compare_live_offline(bag: Path, result: Any, tol_m: float = 1e-9) -> Comparison:
    """Fused points per seq and the final map: positions within ``tol_m``, identical labels."""
    with bagmod.BagReader(bag) as reader:
        live_fused = [to_array(m) for m in reader.decoded(FUSED_TOPIC)] \
            if FUSED_TOPIC in reader.topics else []
        live_map = _last(reader, MAP_TOPIC)
    live = {int(r['seq']): r for rows in live_fused for r in rows}
    offline = {int(r['seq']): r for r in result.fused_rows}
    problems = []
    if set(live) != set(offline):
        problems.append(f'fused seqs differ: {len(set(live) ^ set(offline))} not in both')
    common = sorted(set(live) & set(offline))
    diff = 0.0
    if common:
        a = xyz(np.array([live[s] for s in common]))
        b = xyz(np.array([offline[s] for s in common]))
        diff = float(np.max(np.abs(a - b)))
    mismatches = 0
    if result.map is not None:
        if live_map is None:
            problems.append('the live graph published no map')
        else:
            lm = to_array(live_map)
            om = result.map.rows
            if lm.shape != om.shape:
                problems.append(f'map sizes differ: live {lm.size}, offline {om.size}')
            else:
                mismatches = int(np.sum(lm['label'] != om['label']))
                diff = max(diff, float(np.max(np.abs(xyz(lm) - xyz(om)))) if lm.size else diff)
    if diff > tol_m:
        problems.append(f'positions differ by up to {diff:.3g} m')
    if mismatches:
        problems.append(f'{mismatches} labels differ')
    summary = '; '.join(problems) if problems else \
        f'{len(common)} fused points and the final map identical (max diff {diff:.2g} m)'
    return Comparison(not problems, summary, diff, mismatches)
