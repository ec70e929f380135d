"""Paper Table I on the simulated aluminium slot, with the product's own stage code.

For each noise seed the slot scene is simulated and run through the same functions the live
nodes and ``dmdsm process`` run (``ToFStage`` -> ``fuse_rows``), once with our estimator and
once with the paper's (integer-index eq. 1, same fusion). Contour error = Euclidean distance
of each scan point to the true surface (the scene's ``distance_to_surface``). Also the NEES of
the fused points against the truth (where the noise-free beam meets the surface).

    python bench/table1.py --repeats 20      # seeds 11..30; seed 11 is the fixture bag
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from dmdsm_common.messages import RawArrays
from dmdsm_common.params import resolve_table
from dmdsm_common.pointcloud import unpack_covariance, xyz
from dmdsm_driver.scene import load_scene, scene_path
from dmdsm_driver.simulator import Simulator
from dmdsm_fusion.mle import nees, nees_interval
from dmdsm_fusion.params import TABLE as FUSION_TABLE
from dmdsm_fusion.stage import fuse_rows
from dmdsm_tof.params import TABLE as TOF_TABLE
from dmdsm_tof.params import estimator_config
from dmdsm_tof.stage import ToFStage

PAPER = {'oa': (0.06, 0.06), 'us': (0.15, 0.11), 'fused': (0.05, 0.05)}


def raw_arrays(batch) -> RawArrays:
    """The RawScan content of a simulated batch (as the bag / driver would carry it)."""
    n = len(batch)
    return RawArrays(frame_id=[batch.frame_id] * n, stamp_ns=batch.stamp_ns, seq=batch.seq,
                     scan_id=batch.scan_id, sample_rate=np.full(n, batch.sample_rate),
                     voltage=batch.voltage, position=batch.position,
                     position_cov=batch.position_cov, direction=batch.direction,
                     direction_cov=batch.direction_cov)


def run(repeats: int, first_seed: int = 11) -> dict:
    scene = load_scene(scene_path('aluminum_slot'))
    fusion = resolve_table(FUSION_TABLE)
    stages = {m: ToFStage(estimator_config(resolve_table(TOF_TABLE, {'method': m})))
              for m in ('ours', 'paper')}
    err = {m: {k: [] for k in ('oa', 'us', 'fused')} for m in stages}
    ne = {m: [] for m in stages}
    for seed in range(first_seed, first_seed + repeats):
        batch = Simulator(scene, seed=seed).run()
        raw = raw_arrays(batch)
        truth = {int(s): p for s, p in zip(batch.seq, batch.surface_point)}
        for m, stage in stages.items():
            rows = stage.process(raw).points
            fused = fuse_rows(rows, fusion['shared_pose'], fusion['gate_chi2'])
            for key, sel in (('oa', rows[rows['modality'] == 1]),
                             ('us', rows[rows['modality'] == 2]), ('fused', fused)):
                err[m][key].append(scene.distance_to_surface(xyz(sel)) * 1e3)
            ref = np.array([truth[int(s)] for s in fused['seq']])
            ne[m].append(nees(xyz(fused), unpack_covariance(fused), ref))
    out = {'repeats': repeats, 'seeds': [first_seed, first_seed + repeats - 1]}
    for m in stages:
        out[m] = {k: {'mean': float(np.mean(np.concatenate(v))),
                      'std': float(np.std(np.concatenate(v))),
                      'n': int(np.concatenate(v).size)} for k, v in err[m].items()}
        v = np.concatenate(ne[m])
        out[m]['nees'] = {'mean': float(v.mean()), 'n': int(v.size),
                          'interval95': list(nees_interval(v.size))}
    out['fused_improvement'] = 1.0 - out['ours']['fused']['mean'] / out['paper']['fused']['mean']
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--repeats', type=int, default=20)
    ap.add_argument('--json', help='also write the figures here')
    args = ap.parse_args(argv)
    r = run(args.repeats)
    print(f"Table I, aluminium slot, {r['repeats']} seeds {r['seeds']}: contour error [mm], "
          'mean +- std')
    print(f"{'':8s}{'paper Table I':>16s}{'ours':>18s}{'paper method':>18s}")
    for k in ('oa', 'us', 'fused'):
        o, p = r['ours'][k], r['paper'][k]
        print(f"{k:8s}{PAPER[k][0]:>8.2f} +- {PAPER[k][1]:.2f}"
              f"{o['mean']:>10.3f} +- {o['std']:.3f}{p['mean']:>10.3f} +- {p['std']:.3f}")
    nees_o = r['ours']['nees']
    print(f"fused: ours {100 * r['fused_improvement']:.1f} % below the paper's method; "
          f"NEES {nees_o['mean']:.2f} (n={nees_o['n']}, 95 % interval "
          f"[{nees_o['interval95'][0]:.2f}, {nees_o['interval95'][1]:.2f}])")
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(r, f, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
