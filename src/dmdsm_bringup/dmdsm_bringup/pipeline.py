"""`dmdsm process`: the whole pipeline offline, with the stage code the nodes run.

Reads the RawScans of a bag, runs the ToF stage, the fusion stage and the contour (and the MSM
stage where available) exactly as ``tof_node`` / ``fusion_node`` / ``msm_node`` do — same
functions, same parameter tables, same float32 point-cloud rows between stages — and writes
an output bag holding the input topics and every stage topic, so the live graph and this path
give identical numbers on the same bag. No DDS is involved.
"""

from __future__ import annotations

import contextlib
import functools
import json
import shutil
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dmdsm_common.messages import raw_from_cdr, raw_to_arrays, stamp_to_ns, truth_to_arrays
from dmdsm_common.params import load_params_file, resolve_table
from dmdsm_common.pointcloud import concat_rows, dense_flags, to_cdr, xyz
from dmdsm_driver import bag as bagmod
from dmdsm_fusion.contour import ContourModel
from dmdsm_fusion.params import TABLE as FUSION_TABLE
from dmdsm_fusion.params import contour_config
from dmdsm_fusion.stage import (
    CONTOUR_DTYPE,
    FUSED_DTYPE,
    add_fused,
    contour_rows,
    frame_problem,
    fuse_batch,
    validate_tof_batch,
)
from dmdsm_msm.params import TABLE as MSM_TABLE
from dmdsm_tof.params import TABLE as TOF_TABLE
from dmdsm_tof.params import estimator_config
from dmdsm_tof.stage import TOF_DTYPE, ToFStage

#: threads for the GP contour's chunks offline (the machine's two cores; fusion_node computes
#: its contour in one thread so that it leaves the cores to the per-pulse path)
CONTOUR_THREADS = 2
#: threads classifying chunks offline (scipy's sparse products and numpy's FFTs drop the GIL;
#: a pulse's a_i does not depend on its chunk)
BOSS_THREADS = 2
SCENE_TOPIC = bagmod.SCENE_TOPIC
CLASSES_TOPIC = bagmod.CLASSES_TOPIC
TOF_TOPIC = '/dmdsm/tof/points'
FUSED_TOPIC = '/dmdsm/fusion/points'
CONTOUR_TOPIC = '/dmdsm/fusion/contour'
MAP_TOPIC = '/dmdsm/msm/map'
MSM_CLASSES_TOPIC = '/dmdsm/msm/classes'
BOUNDARIES_TOPIC = '/dmdsm/msm/boundaries'


class PipelineError(RuntimeError):
    """The input cannot be processed (no RawScans, bad parameters...)."""


@dataclass
class PulseResult:
    """Stage outputs of one pulse (rows are None where the pulse was rejected)."""

    msg: Any
    tof: np.ndarray | None
    fused: np.ndarray | None
    reason: str | None = None


@dataclass
class BagInputs:
    """The input bag's topics (name -> rosbags topic info) and its records in file order
    (topic, log time [ns], CDR bytes): what the output bag copies, read once."""

    topics: dict[str, Any]
    records: list[tuple[str, int, bytes]]


@dataclass
class PipelineResult:
    pulses: list[PulseResult]
    contour: np.ndarray
    frame_id: str
    last_stamp: Any
    truth_data: list[bytes] = field(default_factory=list)  # GroundTruth CDR, in bag order
    n_unreadable: int = 0        # RawScan records that could not be read (skipped)
    scene: Any = None            # Scene or None
    msm: Any = None              # MSMStage or None (no model for these classes)
    msm_note: str = ''           # why there is no MSM stage
    probs: np.ndarray | None = None   # (len(fused_rows), H) initial a_i of the scan points
    map: Any = None              # MapResult or None
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    inputs: BagInputs | None = None  # set by run()

    @functools.cached_property
    def truth(self) -> Any:
        """TruthArrays of the bag's GroundTruth messages, or None; deserialised on first use
        (only scores and figures need them: 0.4 s of 10 000 messages otherwise spent)."""
        if not self.truth_data:
            return None
        from rclpy.serialization import deserialize_message

        from dmdsm_msgs.msg import GroundTruth

        return truth_to_arrays([deserialize_message(d, GroundTruth) for d in self.truth_data])

    @functools.cached_property
    def tof_rows(self) -> np.ndarray:
        """Every /dmdsm/tof/points row, in pulse order."""
        rows = [p.tof for p in self.pulses if p.tof is not None]
        return concat_rows(rows, TOF_DTYPE)

    @functools.cached_property
    def fused_rows(self) -> np.ndarray:
        """Every fused scan point, in pulse order."""
        rows = [p.fused for p in self.pulses if p.fused is not None]
        return concat_rows(rows, FUSED_DTYPE)


def node_params(params_file: str | None) -> dict[str, dict[str, Any]]:
    """Resolved parameters of each stage from a ROS 2 params file (or the defaults).

    The file is validated against the nodes' full tables (so a file a node accepts is
    accepted here and vice versa); the transport-only entries (QoS, rates, queues) are then
    dropped, since nothing is transported offline.
    """
    from dmdsm_fusion.fusion_node import NODE_TABLE as FUSION_NODE
    from dmdsm_msm.msm_node import NODE_TABLE as MSM_NODE
    from dmdsm_tof.tof_node import NODE_TABLE as TOF_NODE

    tables = {'tof_node': (TOF_NODE, TOF_TABLE), 'fusion_node': (FUSION_NODE, FUSION_TABLE),
              'msm_node': (MSM_NODE, MSM_TABLE)}
    out = {}
    for node, (full, stage) in tables.items():
        overrides = load_params_file(params_file, node) if params_file else {}
        overrides.pop('use_sim_time', None)
        try:
            values = resolve_table(full, overrides)
        except ValueError as exc:
            raise PipelineError(f'{params_file}: {node}: {exc}') from exc
        out[node] = {k: v for k, v in values.items() if k in stage}
    return out


@dataclass
class _Reading:
    """What a streaming read of the input bag collected besides the RawScans."""

    inputs: BagInputs  # every record, in file order (what the output bag copies)
    truths: list[bytes] = field(default_factory=list)  # GroundTruth CDR (PipelineResult.truth)
    scene: str | None = None
    classes: list[str] | None = None
    last: Any = None  # the last RawScan
    unreadable: int = 0  # RawScan records that are no RawScan (skipped)


def _raw_chunks(reader: bagmod.BagReader, reading: _Reading, chunk: int
                ) -> Iterator[list[Any]]:
    """The bag's RawScans in chunks of ``chunk``, read as they come (``raw_from_cdr``, as
    tof_node and msm_node read them; so the stages start on the first chunk while the rest
    is still on disk); every record, the GroundTruth CDR, the scene text and the ClassSet
    names go to ``reading``. A RawScan record that cannot be read is skipped and counted
    (``reading.unreadable``), as the nodes reject it."""
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    from dmdsm_msgs.msg import ClassSet

    batch: list[Any] = []
    for rec in reader.records():
        reading.inputs.records.append((rec.topic, rec.t_ns, rec.data))
        if rec.topic == bagmod.RAW_TOPIC:
            try:
                batch.append(raw_from_cdr(rec.data))
            except ValueError:
                reading.unreadable += 1
                continue
            if len(batch) == chunk:
                reading.last = batch[-1]
                yield batch
                batch = []
        elif rec.topic == bagmod.TRUTH_TOPIC:
            reading.truths.append(rec.data)
        elif rec.topic == SCENE_TOPIC:
            reading.scene = deserialize_message(rec.data, String).data
        elif rec.topic == CLASSES_TOPIC:
            reading.classes = list(deserialize_message(rec.data, ClassSet).names)
    if batch:
        reading.last = batch[-1]
        yield batch


def _msm_decidable(values: dict[str, Any], reading: _Reading) -> bool:
    """Whether :func:`msm_stage` can be chosen now: msm_node names its model or classes, or
    the bag's ClassSet has been read (else only at the end of the bag)."""
    return bool(values['model'] or values['expected_classes'].strip()
                or reading.classes is not None)


def msm_stage(values: dict[str, Any], classes: list[str] | None) -> tuple[Any, str]:
    """The MSM stage for the msm_node parameters; the model is the one named, else the
    shipped model whose classes equal ``expected_classes`` or the bag's ClassSet. Returns
    (stage or None, a note saying why there is none)."""
    from dmdsm_msm.stage import load_stage, model_for_classes

    values = dict(values)
    if not values['model']:
        wanted = [c.strip() for c in values['expected_classes'].split(',') if c.strip()] or \
            classes
        path = model_for_classes(wanted) if wanted else None
        if path is None:
            return None, (f'no shipped model for the classes {wanted}; give one with --model '
                          f'(or msm_node.model in a --params file)')
        values['model'] = str(path)
    try:
        return load_stage(values), ''
    except ValueError as exc:
        raise PipelineError(f'msm_node: {exc}') from exc


def _classify(stage: Future, msgs: list[Any]) -> np.ndarray | None:
    """BOSS probabilities of the pulses ``msgs`` with the MSM stage ``stage`` will hold
    (None if there is no stage)."""
    msm = stage.result()[0]
    return None if msm is None else msm.classify(raw_to_arrays(msgs).voltage)


def _run_stages(chunks: Iterable[list[Any]], reading: _Reading, tof: ToFStage,
                model: ContourModel, params: dict[str, dict[str, Any]], pool: Any,
                progress: Callable[[int], None] | None
                ) -> tuple[list[PulseResult], list[Future], Any, str]:
    """ToF, checks and fusion per chunk of RawScans (adding the scan points to ``model``);
    the chunk's scan pulses are handed to ``pool`` for classification as soon as the MSM
    stage is known (:func:`_msm_decidable`; chunks before that wait, in order). Returns the
    pulse results, the classification futures in pulse order, the MSM stage and its note."""
    pulses: list[PulseResult] = []
    probs: list[Future] = []
    values = params['msm_node']
    stage: Future | None = None  # (msm stage or None, note), loaded on the BOSS thread
    waiting: list[list[Any]] = []  # scan pulses of chunks read before the stage was known
    contour_frame: str | None = None  # fusion_node's rule: one frame per contour
    for batch in chunks:
        done, scan = [], []
        tofs = tof.process_messages(batch)
        # what fusion_node rejects is not fused here either
        whys = iter(validate_tof_batch([rows for rows, _ in tofs if rows is not None]))
        for msg, (rows, reason) in zip(batch, tofs):
            ok = False
            if rows is not None:
                why = next(whys)
                if why is None:
                    ok = True
                else:
                    reason = f'fusion: {why}'
            done.append((msg, rows, reason, ok))
        # one vectorised fusion per chunk, equal per message to fusing it alone (fuse_batch)
        st: dict = {}
        fused_list = fuse_batch([d[1] for d in done if d[3]],
                                params['fusion_node']['shared_pose'],
                                params['fusion_node']['gate_chi2'], st)
        k = 0  # index into fused_list: one entry per validated message, in order
        for msg, rows, reason, ok in done:
            fused = None
            if ok:
                fused = fused_list[k]
                if fused is None:
                    reason = f"fusion: {st['errors'][k]}"  # what fusion_node rejects too
                else:
                    why = frame_problem(contour_frame, msg.header.frame_id)
                    if why is not None:
                        fused, reason = None, f'fusion: {why}'
                    elif fused.size and contour_frame is None:
                        contour_frame = msg.header.frame_id
                k += 1
            if fused is not None and fused.size:
                scan.append((msg, fused))
            pulses.append(PulseResult(msg, rows, fused, reason))
        add_fused(model, concat_rows([f for _, f in scan], FUSED_DTYPE))  # one add per chunk
        if scan:
            waiting.append([m for m, _ in scan])
        if stage is None and _msm_decidable(values, reading):
            # loaded (scikit-learn imported, ~1 s) on the BOSS thread while this one goes on
            stage = pool.submit(msm_stage, values, reading.classes)
        if stage is not None:
            if stage.done():
                stage.result()  # a model that does not load stops the run here, not at the end
            probs += [pool.submit(_classify, stage, w) for w in waiting]
            waiting = []
        if progress is not None:
            progress(len(batch))
    if stage is None:
        stage = pool.submit(msm_stage, values, reading.classes)
        probs += [pool.submit(_classify, stage, w) for w in waiting]
    msm, msm_note = stage.result()
    return pulses, probs if msm is not None else [], msm, msm_note


class _InlinePool:
    """``ThreadPoolExecutor`` stand-in that runs each task at once in the caller's thread."""

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(fn(*args))
        except Exception as exc:  # noqa: BLE001 - delivered by result(), as a pool would
            fut.set_exception(exc)
        return fut

    def __enter__(self) -> _InlinePool:
        return self

    def __exit__(self, *exc: Any) -> None:
        pass


def run(bag_path: Path, params_file: str | None = None,
        progress: Callable[[int], None] | None = None, chunk: int = 256,
        on_pulses: Callable[[list[PulseResult], BagInputs], None] | None = None,
        threads: bool = True, scores: bool = True, model: str | None = None
        ) -> PipelineResult:
    """Run every stage over the RawScans of ``bag_path`` (in bag order). ``on_pulses`` is
    called with the pulse results (ToF and fusion done) and the input records before the
    contour is computed. ``threads=False`` classifies and computes the contour in this
    thread (same results; for profiling); ``scores=False`` leaves the scores out of
    ``metrics`` (see :func:`metrics`); ``model`` replaces msm_node's ``model`` parameter
    (a model file or a shipped model name)."""
    params = node_params(params_file)
    if model:
        params['msm_node']['model'] = model
    tof = ToFStage(estimator_config(params['tof_node']))
    model = ContourModel(contour_config(params['fusion_node']))
    # The bag is read chunk by chunk while the stages run; BOSS classifies the chunks' scan
    # pulses on BOSS_THREADS more threads while this one reads and runs the next chunk's ToF
    # and then the contour (numpy releases the GIL in the FFTs and products; a series' probabilities
    # do not depend on what it is batched with), the contour's chunks on two more threads
    # (identical rows: each chunk is independent).
    with bagmod.BagReader(bag_path) as reader, \
            (ThreadPoolExecutor(max_workers=BOSS_THREADS, thread_name_prefix='boss') if threads
             else _InlinePool()) as pool, \
            (ThreadPoolExecutor(max_workers=CONTOUR_THREADS, thread_name_prefix='contour')
             if threads else contextlib.nullcontext()) as contour_pool:
        reading = _Reading(BagInputs(dict(reader.topics), []))
        pulses, futures, msm, msm_note = _run_stages(
            _raw_chunks(reader, reading, chunk), reading, tof, model, params, pool, progress)
        if not pulses:
            unreadable = (f' ({reading.unreadable} records could not be read as RawScans)'
                          if reading.unreadable else '')
            raise PipelineError(f'{bag_path} holds no {bagmod.RAW_TOPIC} messages{unreadable}')
        inputs = reading.inputs
        if on_pulses is not None:
            on_pulses(pulses, inputs)
        contour = (contour_rows(model, contour_pool) if len(model)
                   else np.zeros(0, CONTOUR_DTYPE))
        probs = [f.result() for f in futures]
    from builtin_interfaces.msg import Time

    last = reading.last
    result = PipelineResult(pulses=pulses, contour=contour, frame_id=last.header.frame_id,
                            last_stamp=Time(sec=last.header.stamp.sec,
                                            nanosec=last.header.stamp.nanosec),
                            params=params, msm=msm, msm_note=msm_note,
                            truth_data=reading.truths, inputs=inputs,
                            n_unreadable=reading.unreadable)
    if result.msm is not None:
        result.probs = (np.concatenate(probs) if probs
                        else np.zeros((0, result.msm.n_classes)))
        if len(result.probs):
            result.map = result.msm.build_map(result.fused_rows, result.probs, contour)
    if reading.scene is not None:
        import yaml

        from dmdsm_driver.scene import scene_from_dict

        result.scene = scene_from_dict(yaml.safe_load(reading.scene), check_range=False)
    result.metrics = metrics(result, scores)
    return result


def _err_stats(err_m: np.ndarray) -> dict[str, float]:
    err_mm = err_m[np.isfinite(err_m)] * 1e3
    if err_mm.size == 0:
        return {'mean': None, 'std': None, 'n': 0}  # JSON null: no point of that modality
    return {'mean': float(err_mm.mean()), 'std': float(err_mm.std()), 'n': int(err_mm.size)}


def metrics(result: PipelineResult, scores: bool = True) -> dict[str, Any]:
    """SPEC §7 metrics where the bag has truth, plus counts (``scores=False``: the counts
    only, without the contour errors and the TPR ablation, which builds the map three more
    times)."""
    out: dict[str, Any] = {
        'n_pulses': len(result.pulses),
        'n_rejected': sum(1 for p in result.pulses if p.tof is None),
        'n_unreadable': result.n_unreadable,
        'n_scan_points': int(result.fused_rows.size),
        'n_contour_points': int(result.contour.size),
    }
    if not scores:
        return out
    if result.scene is not None:
        tof, fused = result.tof_rows, result.fused_rows
        dist = result.scene.distance_to_surface
        out['contour_error_mm'] = {
            'oa': _err_stats(dist(xyz(tof[tof['modality'] == 1]))),
            'us': _err_stats(dist(xyz(tof[tof['modality'] == 2]))),
            'fused': _err_stats(dist(xyz(fused))),
        }
    else:  # the errors are distances to the scene's true surface, not to truth points
        out['contour_error'] = (f'needs the scene ({SCENE_TOPIC}, written by dmdsm simulate '
                                'and recorded by dmdsm run --sim); this bag has none')
    if result.msm is not None and result.truth is not None and result.probs is not None \
            and len(result.probs):
        out['tpr'] = tpr_ablation(result)
        out['classes'] = result.msm.class_names
    elif result.msm_note:
        out['msm'] = result.msm_note
    return out


def true_labels(result: PipelineResult) -> np.ndarray:
    """True class index (into the model's classes) of each fused scan point; -1 if the
    true class is not one of the model's."""
    names = {n: i for i, n in enumerate(result.msm.class_names)}
    by_seq = {int(s) & 0xFFFFFFFF: n for s, n in zip(result.truth.seq, result.truth.label_name)}
    return np.array([names.get(by_seq.get(int(s), ''), -1) for s in result.fused_rows['seq']],
                    dtype=np.int64)


def tpr_ablation(result: PipelineResult) -> dict[str, float]:
    """TPR of the scan points: BOSS alone, LNF only (+ SVM), MBS only, LNF + MBS."""
    from dataclasses import replace

    truth = true_labels(result)
    truth_sorted = truth[np.argsort(result.fused_rows['seq'], kind='stable')]
    out = {'initial': float(np.mean(np.argmax(result.probs, axis=1) == truth))}
    base = result.msm.config
    for key, lnf_on, mbs_on in (('lnf', True, False), ('mbs', False, True),
                                ('lnf_mbs', True, True)):
        if lnf_on == base.use_lnf and mbs_on == base.use_mbs and result.map is not None:
            labels = result.map.result.labels  # the configured pipeline's own map
        else:
            stage = type(result.msm)(result.msm.model, replace(base, use_lnf=lnf_on,
                                                               use_mbs=mbs_on))
            labels = stage.build_map(result.fused_rows, result.probs).result.labels
        out[key] = float(np.mean(labels == truth_sorted))
    return out


def _write_pulses(writer: bagmod.BagWriter, inputs: BagInputs,
                  pulses: list[PulseResult]) -> None:
    """The input topics copied unchanged, then /dmdsm/tof/points and /dmdsm/fusion/points of
    every pulse (straight to CDR with to_cdr: the bytes serialize_message writes, without
    building 20 000 messages)."""
    for topic, info in inputs.topics.items():
        writer.add_topic(topic, info.msgtype, info.offered_qos or None,
                         msgdef=info.msgdef, rihs01=info.rihs01)
    for topic, t_ns, data in inputs.records:
        writer.write(topic, t_ns, data)
    cloud_type = 'sensor_msgs/msg/PointCloud2'
    for topic in (TOF_TOPIC, FUSED_TOPIC):
        writer.add_topic(topic, cloud_type)
    done = [p for p in pulses if p.tof is not None]
    # is_dense of every cloud in one pass per topic (what to_cdr would find per cloud)
    dense_tof = dense_flags([p.tof for p in done], TOF_DTYPE)
    dense_fused = iter(dense_flags([p.fused for p in done if p.fused is not None],
                                   FUSED_DTYPE))
    for p, d_tof in zip(done, dense_tof):
        t_ns = stamp_to_ns(p.msg.header.stamp)
        header = (p.msg.header.frame_id, p.msg.header.stamp)
        writer.write(TOF_TOPIC, t_ns, to_cdr(p.tof, *header, is_dense=d_tof))
        if p.fused is not None:  # fusion_node publishes nothing for a cloud it rejects
            writer.write(FUSED_TOPIC, t_ns, to_cdr(p.fused, *header, is_dense=next(dense_fused)))


def _write_products(writer: bagmod.BagWriter, result: PipelineResult) -> None:
    """The contour, and the MSM classes, map and boundaries where there is an MSM stage."""
    from rclpy.serialization import serialize_message

    cloud_type = 'sensor_msgs/msg/PointCloud2'
    writer.add_topic(CONTOUR_TOPIC, cloud_type, [bagmod.qos(keep_all=False, depth=2)])
    t_last = stamp_to_ns(result.last_stamp)
    writer.write(CONTOUR_TOPIC, t_last, to_cdr(result.contour, result.frame_id, result.last_stamp))
    if result.msm is not None:
        from dmdsm_msgs.msg import ClassSet

        writer.add_topic(MSM_CLASSES_TOPIC, 'dmdsm_msgs/msg/ClassSet', [bagmod.LATCHED])
        classes = ClassSet(names=result.msm.class_names)
        classes.header.stamp = result.last_stamp
        writer.write(MSM_CLASSES_TOPIC, t_last, serialize_message(classes))
    if result.map is not None:
        from dmdsm_msm.markers import boundary_cdr

        writer.add_topic(MAP_TOPIC, cloud_type, [bagmod.qos(keep_all=False, depth=2)])
        writer.add_topic(BOUNDARIES_TOPIC, 'visualization_msgs/msg/MarkerArray',
                         [bagmod.qos(keep_all=False, depth=2)])
        writer.write(MAP_TOPIC, t_last,
                     to_cdr(result.map.rows, result.frame_id, result.last_stamp))
        writer.write(BOUNDARIES_TOPIC, t_last, boundary_cdr(
            result.map, result.contour, result.frame_id, result.last_stamp,
            result.msm.class_names))


def _writer(out_bag: Path) -> bagmod.BagWriter:
    return bagmod.BagWriter(out_bag, flush_period_s=5.0)  # nothing is live: flush every 5 s


def write_bag(result: PipelineResult, out_bag: Path) -> None:
    """OUT: the input topics copied unchanged (the records ``run`` read), then every stage
    topic."""
    with _writer(out_bag) as writer:
        _write_pulses(writer, result.inputs, result.pulses)
        _write_products(writer, result)


def process(bag_path: Path, out_bag: Path, params_file: str | None = None,
            progress: Callable[[int], None] | None = None, scores: bool = True,
            model: str | None = None) -> PipelineResult:
    """``run`` + ``write_bag`` in one pass, the same bag: the input copy and the per-pulse
    clouds are written on a thread while this one computes the contour and the map (writing
    is compression and I/O; the contour is numpy). ``out_bag`` must not exist."""
    writer = _writer(out_bag)
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix='bag-writer')
    pending: list[Future] = []

    def start(pulses: list[PulseResult], inputs: BagInputs) -> None:
        pending.append(pool.submit(_write_pulses, writer, inputs, pulses))

    try:
        result = run(bag_path, params_file, progress, on_pulses=start, scores=scores,
                     model=model)
        for fut in pending:
            fut.result()  # the writer thread's exception, if any, is raised here
        _write_products(writer, result)
    except BaseException:
        pool.shutdown(wait=True)  # the writer is done with the bag before it is closed
        writer.close()
        shutil.rmtree(out_bag, ignore_errors=True)  # no half-written output (we created it)
        raise
    pool.shutdown(wait=True)
    writer.close()
    return result


def write_metrics(result: PipelineResult, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result.metrics, indent=2, sort_keys=True) + '\n')
