"""Perception accuracy and speed on held-out rendered scenes, in normal and in dim light.

Run: ``.venv/bin/python benchmarks/perception.py [--scenes 100] [--json out.json]``.

Scenes: ``--scenes`` random scenes per light condition with seeds from ``EVAL_SEED_BASE``
(training uses seeds from ``TRAIN_SEED_BASE``; the ranges never meet), plus the built-in
scenarios (normal light: ``default``, ``cluttered``, ``moving`` at t = 0; dim light:
``dim-light``, and ``cluttered`` with its light dimmed) at three seeds each. The arm is at
``Q_VIEW``, the frame is the overhead camera's 640×480 RGB-D image. The simulator's
segmentation and object poses grade; they never reach the pipeline.

Metrics: detection precision and recall (every detection, confident or not, matched to a
visible object by mask IoU ≥ 0.5), shape and material accuracy of the matched detections,
3-D position error, yaw error (boxes modulo a quarter turn, since a box's size is reported
along its yaw; lying cylinders modulo a half turn), dimension error (largest error over an
object's sizes, a box's horizontal sizes sorted), the share of objects perceived confidently,
and the share of confident reports that are wrong (a false detection, a wrong shape or
material, or a position more than 2 cm off). Latency: one core, after warm-up, of
``Perception.perceive`` (detection + classification + pose of the full frame; rendering not
included), median and p99 over the frames, with the arm still between frames (the static
self-filter cache warm, as on the robot), and separately for the first frame after the arm
moved (cache cold).

``--close-look``: the supervisor's closer look (``SupervisorConfig.look_closer``) instead, in
normal light on the same scenes: each object's overhead estimate (the careful look: 640×480,
mirrored), and the wrist camera's with the TCP 10 cm above the object's centre pointing down
(a pre-grasp's height; mirrored), each the detection nearest the object's true position within
2 cm. Reported: the close view alone (confident answers, and of those the wrong ones), and the
rule's effect on the objects the overhead view left class-uncertain (how many the combined
evidence, :func:`~adaptarm.perception.pipeline.settle`, makes confident, and how many of those
have the wrong class).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import time
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from adaptarm.benchmarks._timing import machine, pin_one_core, print_report
from adaptarm.controller.grasp import top_grasp_rotation
from adaptarm.controller.ik import IkSolver
from adaptarm.controller.supervisor import CLOSER_PLAUSIBLE
from adaptarm.errors import NoSolutionFound
from adaptarm.models.robot import Q_READY, Q_VIEW
from adaptarm.perception.cellmap import CellMap
from adaptarm.perception.classifier import Classifier
from adaptarm.perception.dataset import (
    EVAL_SEED_BASE,
    dim_lighting,
    match_detections,
    normal_lighting,
    random_scenario,
    shape_class,
)
from adaptarm.perception.pipeline import (
    CannotPerceive,
    ObjectEstimate,
    Perception,
    plausible_materials,
    settle,
)
from adaptarm.sim.scenario import Scenario, load_scenario
from adaptarm.sim.world import World

TARGETS = {
    "precision": (">=", 0.98),
    "recall": (">=", 0.98),
    "shape_accuracy": (">=", 0.97),
    "material_accuracy": (">=", 0.90),
    "position_error_p95_mm": ("<=", 5.0),
    "yaw_error_p95_deg": ("<=", 5.0),
    "latency_p50_ms": ("<=", 30.0),
    "confidently_wrong": ("<=", 0.01),
}
WRONG_POSITION = 0.02  # [m] a confident report farther off than this is wrong


def _scenes(light: str, n: int) -> list[tuple[str, Scenario, int]]:
    lighting = normal_lighting() if light == "normal" else dim_lighting()
    out = []
    builtins = (
        ("default", "cluttered", "moving") if light == "normal" else ("dim-light", "cluttered")
    )
    for name in builtins:
        sc = load_scenario(name)
        if light == "dim" and name == "cluttered":
            sc = dataclasses.replace(sc, name="cluttered-dim", lighting=lighting)
        for seed in range(3):
            out.append((sc.name, sc, EVAL_SEED_BASE + 900_000 + seed))
    for i in range(n):
        seed = EVAL_SEED_BASE + (0 if light == "normal" else 500_000) + i
        sc = random_scenario(np.random.default_rng(seed), lighting=lighting, name="random")
        out.append(("random", sc, seed))
    return out


def _true_yaw(quat_wxyz: np.ndarray, cls: str) -> float:
    R = Rotation.from_quat(quat_wxyz[[1, 2, 3, 0]]).as_matrix()
    axis = R[:, 0] if cls == "box" else R[:, 2]
    return math.atan2(axis[1], axis[0])


def _yaw_error(est: float, true: float, period: float) -> float:
    d = (est - true) % period
    return min(d, period - d)


def _dims(cls: str, size: tuple[float, ...]) -> np.ndarray:
    if cls == "box":
        return np.array([*sorted(size[:2]), size[2]])
    return np.asarray(size, dtype=float)


def evaluate(light: str, n: int, classifier: Classifier, mirrored: bool = False) -> dict[str, Any]:
    tp = fp = fn = 0
    shape_ok, mat_ok, pos, yaw, dims = [], [], [], [], []
    confident = confident_wrong = perceived = 0
    latency, cold = [], []
    cannot = 0
    pipelines: dict[Any, Perception] = {}
    for _, scenario, seed in _scenes(light, n):
        with World(scenario, seed=seed) as world:
            world.reset(seed=seed, q=Q_VIEW)
            frame = world.render("overhead", 640, 480)
            truth = world.segmentation("overhead", 640, 480)
            objects = world.active_scenario.objects
            states = world.truth()
        cell = CellMap.from_scenario(scenario)
        key = (cell.fixtures, cell.bins)
        if key not in pipelines:
            pipelines[key] = Perception(cell, classifier=classifier)
            t0 = time.perf_counter()
            with contextlib.suppress(CannotPerceive):
                pipelines[key].perceive(frame, Q_VIEW, mirrored=mirrored)
            cold.append(time.perf_counter() - t0)
        perception = pipelines[key]
        t0 = time.perf_counter()
        try:
            obs = perception.perceive(frame, Q_VIEW, mirrored=mirrored)
        except CannotPerceive:
            cannot += 1
            fn += len(objects)
            continue
        latency.append(time.perf_counter() - t0)
        visible = {k for k in range(len(objects)) if (truth == k).sum() >= 20}
        matches = [
            m
            for m in match_detections(obs.segmentation.labels, truth, len(objects))
            if m.object in visible
        ]
        by_det = {id(e.detection): e for e in obs.all}
        matched_ids = set()
        for m in matches:
            est = by_det[id(obs.segmentation.detections[m.detection])]
            matched_ids.add(id(est))
            obj = objects[m.object]
            cls = shape_class(obj)
            s_ok = est.shape_class == cls
            m_ok = est.material == obj.material
            shape_ok.append(s_ok)
            mat_ok.append(m_ok)
            err = float(np.linalg.norm(est.position - states[m.object].position))
            pos.append(err)
            if s_ok and cls in ("box", "cylinder_lying"):
                period = math.pi / 2 if cls == "box" else math.pi
                yaw.append(_yaw_error(est.yaw, _true_yaw(states[m.object].quat, cls), period))
            if s_ok:
                dims.append(float(np.max(np.abs(_dims(cls, est.size) - _dims(cls, obj.size)))))
            if est in obs.objects:
                perceived += 1
                confident += 1
                if not (s_ok and m_ok and err <= WRONG_POSITION):
                    confident_wrong += 1
        tp += len(matches)
        fn += len(visible) - len(matches)
        extra = [e for e in obs.all if id(e) not in matched_ids]
        fp += len(extra)
        for e in extra:
            if e in obs.objects:
                confident += 1
                confident_wrong += 1
    ms = np.array(latency) * 1e3
    n_obj = tp + fn
    return {
        "light": light,
        "frames": len(latency) + cannot,
        "objects": n_obj,
        "cannot_perceive_frames": cannot,
        "precision": tp / max(tp + fp, 1),
        "recall": tp / max(n_obj, 1),
        "shape_accuracy": float(np.mean(shape_ok)) if shape_ok else math.nan,
        "material_accuracy": float(np.mean(mat_ok)) if mat_ok else math.nan,
        "position_error_median_mm": float(np.median(pos) * 1e3) if pos else math.nan,
        "position_error_p95_mm": float(np.percentile(pos, 95) * 1e3) if pos else math.nan,
        "yaw_error_median_deg": float(np.degrees(np.median(yaw))) if yaw else math.nan,
        "yaw_error_p95_deg": float(np.degrees(np.percentile(yaw, 95))) if yaw else math.nan,
        "dimension_error_median_mm": float(np.median(dims) * 1e3) if dims else math.nan,
        "dimension_error_p95_mm": float(np.percentile(dims, 95) * 1e3) if dims else math.nan,
        "perceived_confidently": perceived / max(n_obj, 1),
        "confident_reports": confident,
        "confidently_wrong": confident_wrong / max(confident, 1),
        "latency_p50_ms": float(np.median(ms)) if len(ms) else math.nan,
        "latency_p99_ms": float(np.percentile(ms, 99)) if len(ms) else math.nan,
        "latency_cold_ms": float(np.median(cold) * 1e3) if cold else math.nan,
    }


CLOSE_HEIGHT = 0.10  # [m] of the TCP above the object's centre in the close look
CLASS_REASONS = ("shape_uncertain", "material_uncertain")


def _nearest(estimates: list[ObjectEstimate], p: np.ndarray) -> ObjectEstimate | None:
    best, dist = None, 0.02
    for e in estimates:
        d = float(np.linalg.norm(np.asarray(e.position)[:2] - p[:2]))
        if d < dist:
            best, dist = e, d
    return best


def evaluate_close(n: int, classifier: Classifier) -> dict[str, Any]:
    """The closer look on the normal-light scenes (see the module docstring)."""
    ik = IkSolver()
    objects_n = unreachable = 0
    close_seen = close_conf = close_wrong = 0
    unsure = settled = settled_wrong = wrong_bounded = 0
    cases: list[dict[str, Any]] = []  # every overhead class-uncertain object
    pipelines: dict[Any, Perception] = {}
    for _, scenario, seed in _scenes("normal", n):
        cell = CellMap.from_scenario(scenario)
        key = (cell.fixtures, cell.bins)
        perception = pipelines.setdefault(key, Perception(cell, classifier=classifier))
        with World(scenario, seed=seed) as world:
            world.reset(seed=seed, q=Q_VIEW)
            try:
                far_obs = perception.perceive(
                    world.render("overhead", 640, 480), Q_VIEW, mirrored=True
                )
            except CannotPerceive:
                continue
            objects, states = world.active_scenario.objects, world.truth()
            for k, obj in enumerate(objects):
                p = np.asarray(states[k].position)
                objects_n += 1
                T = np.eye(4)
                T[:3, :3] = top_grasp_rotation(0.0)
                T[:3, 3] = p + np.array([0.0, 0.0, CLOSE_HEIGHT])
                try:
                    result = ik.solve(T, Q_READY)
                except NoSolutionFound:
                    unreachable += 1
                    continue
                world.reset(seed=seed, q=result.q)
                try:
                    obs = perception.perceive(
                        world.render("wrist", 640, 480), result.q, 0.08, mirrored=True
                    )
                except CannotPerceive:
                    continue
                close = _nearest(obs.all, p)
                cls = shape_class(obj)
                if close is not None:
                    close_seen += 1
                    if close in obs.objects:
                        close_conf += 1
                        close_wrong += (close.shape_class, close.material) != (cls, obj.material)
                far = _nearest(far_obs.uncertain, p)
                if far is None or far.reason not in CLASS_REASONS:
                    continue
                unsure += 1
                if close is None:
                    continue
                both = settle(far, close)
                ok = both.confidence >= perception.config.min_confidence
                wrong = (both.shape_class, both.material) != (cls, obj.material)
                # the supervisor squeezes under the crush limit of every plausible material
                bounded = obj.material in plausible_materials(
                    far, close, both, threshold=CLOSER_PLAUSIBLE
                )
                settled += ok
                settled_wrong += ok and wrong
                wrong_bounded += ok and wrong and bounded
                cases.append(
                    {
                        "scene": seed,
                        "truth": f"{obj.material} {cls}",
                        "overhead": f"{far.material} {far.shape_class} {far.confidence:.2f}",
                        "close": f"{close.material} {close.shape_class} {close.confidence:.2f}",
                        "combined": f"{both.material} {both.shape_class} {both.confidence:.2f}",
                        "settled": ok,
                        "right": not wrong,
                        "true_material_plausible": bounded,
                    }
                )
    return {
        "objects": objects_n,
        "no_ik_solution": unreachable,
        "close_view_detected": close_seen,
        "close_view_confident": close_conf,
        "close_view_confidently_wrong": close_wrong,
        "overhead_class_uncertain": unsure,
        "settled_by_both_views": settled,
        "settled_wrongly": settled_wrong,
        "settled_wrongly_squeezed_for_the_true_material": wrong_bounded,
        "cases": cases,
    }


def _close_main(args: argparse.Namespace, classifier: Classifier) -> dict[str, Any]:
    counts = evaluate_close(args.scenes, classifier)
    result = {
        "benchmark": "perception_close_look",
        "scenes": args.scenes,
        **counts,
        "machine": machine(),
    }
    rows: list[list[object]] = [
        ["measure", "value"],
        *[[k, v] for k, v in counts.items() if k != "cases"],
    ]
    print_report(
        "The closer look (wrist camera 10 cm above each object, normal light)", result, rows
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return result


def _verdict(name: str, value: float) -> str:
    if name not in TARGETS:
        return ""
    op, target = TARGETS[name]
    ok = value >= target if op == ">=" else value <= target
    return f"{op} {target:g} {'ok' if ok else 'MISSED'}"


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=100, help="random scenes per light")
    parser.add_argument("--json", default=None, help="also write the JSON result here")
    parser.add_argument(
        "--mirrored",
        action="store_true",
        help="classify each crop also mirrored and average (the supervisor's confirming look)",
    )
    parser.add_argument(
        "--close-look",
        action="store_true",
        help="evaluate the supervisor's closer look with the wrist camera instead",
    )
    args = parser.parse_args(argv)
    pin_one_core()
    torch.set_num_threads(1)
    classifier = Classifier.load()
    if args.close_look:
        return _close_main(args, classifier)
    results = {
        light: evaluate(light, args.scenes, classifier, args.mirrored)
        for light in ("normal", "dim")
    }
    result = {
        "benchmark": "perception",
        "scenes_per_light": args.scenes,
        "mirrored": args.mirrored,
        **results,
        "targets": {k: list(v) for k, v in TARGETS.items()},
        "machine": machine(),
    }
    rows: list[list[object]] = [["metric", "normal", "dim", "target (normal light unless said)"]]
    for key in results["normal"]:
        if key == "light":
            continue
        a, b = results["normal"][key], results["dim"][key]
        fmt = (
            (lambda v: f"{v:.4f}")
            if isinstance(a, float) and abs(a) <= 1.0
            else (lambda v: f"{v:.2f}" if isinstance(v, float) else str(v))
        )
        target = _verdict(key, a)
        if key == "confidently_wrong":  # the target is set for dim light
            target = f"dim: {_verdict(key, b)}"
        rows.append([key, fmt(a), fmt(b), target])
    print_report("Perception on held-out scenes (overhead camera, 640×480, one core)", result, rows)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
