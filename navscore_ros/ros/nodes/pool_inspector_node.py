"""pool_inspector_node: what is my planner's candidate pool like on this bag, live?

Subscribes ``/navscore/scene`` and ``/navscore/candidates``, pairs each scene with its pool by scene
token, and for every pair asks the two services of the runtime:

- ``/navscore/label_candidates`` (labeler_node): the EPDMS sub-scores of every proposal;
- ``/navscore/generate_rungs`` (rung_generator_node): the designed rungs for the scene + pool.

It then prints one line per scene (stdout) ::

    scene 3 900603618a11882b: pool 20 (dd20)  own pick EPDMS 1.000  best-of-20 1.000  fail NC 15% DAC 10%  rungs lateral 4/0 longitudinal 0/4 (emitted/masked)

- *own pick*: the proposal with the highest ``planner_scores`` (what the planner would drive);
- *best-of-N*: the pool's best EPDMS (the ceiling a perfect scorer could reach);
- *fail NC / DAC*: fraction of the proposals with NC == 0 / DAC == 0 (as ``navscore planners stats``);
- *rungs*: per design, how many rungs were emitted and how many masked.

EC needs the previous frame: when a scene's ``previous_token`` is a scene this node labeled before, the
own pick's simulated states of that scene are sent as ``previous_states`` (one rollout for all
proposals), exactly like ``navscore planners stats``; otherwise EC is undefined (NaN) and EPDMS is
computed without it. A scene whose previous scene is still being labeled waits for it.

At the end (``expect`` scenes done, ``timeout_s`` passed, or Ctrl-C) it prints the totals and, with
``summary_json``, writes them (plus one record per scene) to that file. The pool statistics are
accumulated by ``core/planners/stats.py::PoolStats`` (the table of ``navscore planners stats``), so the
summary also holds its EC rates (``ec_frames``, ``own_pick_ec_rate``, ``best_of_n_ec_rate``,
``proposal_ec_rate``), ``nc_below_one_rate``, ``own_pick_is_best_rate``, ``mean_proposal_epdms`` and the
pool-shape keys (``spread_m``, ``min_ade_m``, ...; ``human_epdms`` stays null: the human trajectory is not
labeled here); a value that is undefined (NaN, or any rate before the first scene) is written as null.

Parameters (``--ros-args -p name:=value``): :class:`InspectorParams`. Exit status 1 when it stops with fewer
than ``expect`` inspected scenes.

Robustness: a message that fails to decode or validate is logged (one warning) and skipped; a pool
whose scene never arrives (or the reverse) is dropped from the bounded buffer and counted as
unmatched (as is one whose partner has not come within ``pair_timeout_s``); a service answer
``success=false``, an exception or a timeout is logged and the scene counted as failed; the node keeps
going. A scene or pool lost before this node took it (sent before it matched, or a full queue) is
counted dropped and warned (``ros/counting.py::subscribe_counted``); the totals line reports the dropped
and still-unpaired messages, and the counts per topic are logged at exit. Service calls are asynchronous (``call_async`` + done callbacks):
nothing blocks inside a callback, so the single-threaded bounded spin loop of ``ros/lifecycle.py`` serves
both subscriptions and both clients.

Run (with labeler_node, rung_generator_node, planner_node and a scene source running)::

    make run NODE=pool_inspector_node ARGS="--ros-args -p expect:=8 -p summary_json:=runs/pool.json"
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import navscore_msgs.msg
import numpy as np
from navscore_msgs.srv import GenerateRungs, LabelCandidates
from rclpy.node import Node

from navscore_ros.core.planners.stats import PoolStats
from navscore_ros.core.rungs import DESIGNS, RANDOM_DESIGNS
from navscore_ros.core.scene import SIM_STEPS, CandidatePool, SceneValidationError, check_pool_matches
from navscore_ros.foundation.files import json_text
from navscore_ros.ros import counting, lifecycle, params, qos
from navscore_ros.wire import mapping
from navscore_ros.wire.names import CANDIDATES_TOPIC, LABEL_SERVICE, RUNGS_SERVICE, SCENE_TOPIC

STATE_DIM = 11
DISPATCH_PERIOD_S = 0.05
PREVIOUS_KEPT = 32  # own-pick rollouts kept for EC of the next frame


@dataclass(eq=False)  # identity comparison: pairs live in lists
class Pair:
    """A scene and its pool, with the pending service calls."""

    token: str
    previous_token: str
    scene_msg: object
    pool_msg: object
    pool: CandidatePool
    human_trajectory: np.ndarray | None
    sent_at: float = 0.0
    label_future: object = None
    rungs_future: object = None
    used_previous: bool = False


class PoolLabels(NamedTuple):
    """A LabelCandidates answer's sub-scores as (N,) arrays: what :meth:`PoolStats.add` reads."""

    epdms: np.ndarray
    NC: np.ndarray
    DAC: np.ndarray
    EC: np.ndarray

    @classmethod
    def from_msgs(cls, scores) -> PoolLabels:
        """N ``navscore_msgs.msg.SubScores`` -> the arrays (NaN kept)."""
        values = [mapping.msg_to_subscores(s) for s in scores]
        return cls(*(np.array([v[name] for v in values], float) for name in cls._fields))


@dataclass
class Totals:
    """Running totals over the inspected scenes (what the summary reports): the node's own counts, the
    rung counts per design, one record per scene, and the pool statistics in a :class:`PoolStats`."""

    inspected: int = 0
    failed: int = 0
    bad_messages: int = 0
    unmatched: int = 0
    dropped: dict = field(default_factory=dict)  # "scenes" / "pools" -> lost before this node took them
    pool: PoolStats = field(default_factory=PoolStats)
    rungs: dict = field(default_factory=dict)  # design -> {"emitted", "masked", "masked_reasons": {reason: n}}
    scenes: list = field(default_factory=list)

    def summary(self) -> dict:
        stats = self.pool.summary()
        for key, value in stats.items():  # undefined (NaN, or any rate before the first scene) -> null
            if isinstance(value, float) and (not math.isfinite(value) or not self.pool.scenes):
                stats[key] = None
        return {
            "scenes": self.inspected,
            "failed": self.failed,
            "bad_messages": self.bad_messages,
            "unmatched": self.unmatched,
            "dropped": dict(self.dropped),
            **{key: value for key, value in stats.items() if key != "scenes"},
            "rungs": self.rungs,
            "per_scene": self.scenes,
        }


def _finite_or_none(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class InspectorParams:
    # scenes inspected or failed; then the node exits
    expect: int = params.param(0, "stop after this many scenes (0 = run forever)",
                               params.at_least(0, "0 = run until Ctrl-C"))
    timeout_s: float = params.param(0.0, "stop after this long (0 = no limit)", params.at_least(0, "0 = no limit"))
    summary_json: str = params.param("", "write the totals to this JSON file")  # at the end; '' = don't
    # a service call unanswered after this long counts as failed
    service_timeout_s: float = params.param(60.0, "service call timeout", params.above(0))
    # '' = the rung generator's configured ones; an unknown one is a startup error
    designs: str = params.param("", "rung designs, comma-separated ('' = configured)",
                                params.each_of(*DESIGNS, *RANDOM_DESIGNS))
    max_in_flight: int = params.param(4, "scene pairs labeled at once", params.at_least(1))
    # unmatched scenes / pools kept while waiting for their partner; the oldest is dropped (and counted as
    # unmatched) beyond that
    buffer: int = params.param(64, "unmatched scenes/pools kept", params.at_least(1))
    # a scene or pool whose partner has not come after this long is dropped, counted unmatched and warned
    pair_timeout_s: float = params.param(30.0, "drop a scene/pool without partner after this long (0 = never)",
                                         params.at_least(0, "0 = wait forever"))
    # labeling is slower than a replay, so the scenes and pools wait here instead of overflowing a short queue
    depth: int = params.param(1000, "subscription queue depth", params.at_least(1))
    scene_topic: str = params.param(SCENE_TOPIC, "Scene topic", params.topic_name)
    candidates_topic: str = params.param(CANDIDATES_TOPIC, "CandidatePool topic", params.topic_name)
    label_service: str = params.param(LABEL_SERVICE, "LabelCandidates service", params.service_name)
    rungs_service: str = params.param(RUNGS_SERVICE, "GenerateRungs service", params.service_name)


class PoolInspectorNode(Node):
    def __init__(self):
        super().__init__("pool_inspector_node")
        self.params = p = params.declare_all(self, InspectorParams)
        self.designs = [d.strip() for d in p.designs.split(",") if d.strip()]

        self.label_client = self.create_client(LabelCandidates, p.label_service)
        self.rungs_client = self.create_client(GenerateRungs, p.rungs_service)
        self.counts = {"scenes": counting.Counts("pool_inspector_node scenes", ("received", "paired")),
                       "pools": counting.Counts("pool_inspector_node pools", ("received", "paired"))}
        counting.subscribe_counted(self, self.counts["scenes"], navscore_msgs.msg.Scene, p.scene_topic,
                                   self._on_scene, qos.reliable_qos(p.depth))
        counting.subscribe_counted(self, self.counts["pools"], navscore_msgs.msg.CandidatePool, p.candidates_topic,
                                   self._on_pool, qos.reliable_qos(p.depth))
        self.totals = Totals()
        self.exit_code = 0
        # token -> (Scene msg, Scene, arrival time) waiting for its pool; token -> (pool msg, CandidatePool, arrival)
        self._scenes: OrderedDict[str, tuple] = OrderedDict()
        self._pools: OrderedDict[str, tuple] = OrderedDict()
        self._queue: list[Pair] = []  # paired, waiting for services / their previous frame
        self._in_flight: list[Pair] = []
        self._previous: OrderedDict[str, np.ndarray] = OrderedDict()  # token -> own pick states (41, 11)
        self._services_ready = False
        self._warned_wait = False
        self._finished = False
        self._reported = False
        self._start = time.monotonic()
        self.create_timer(DISPATCH_PERIOD_S, self._dispatch)
        self.get_logger().info(
            f"inspecting pools: {p.scene_topic} + {p.candidates_topic} -> {p.label_service}, {p.rungs_service}"
            + (f" (expecting {p.expect} scenes)" if p.expect else ""))

    # -- matching -------------------------------------------------------------------------------------

    def _on_scene(self, msg) -> None:
        token = getattr(msg, "token", "") or "<empty>"
        try:
            scene = mapping.msg_to_scene(msg)
        except Exception as exc:  # a bad message is skipped, the node keeps going
            self.totals.bad_messages += 1
            self.counts["scenes"].skip("bad message")
            lifecycle.log_bad_request(self, f"skipping bad scene message {token!r}", exc)
            return
        if scene.token in self._pools:
            pool_msg, pool, _ = self._pools.pop(scene.token)
            self._pair(msg, scene, pool_msg, pool)
            return
        self._remember(self._scenes, scene.token, (msg, scene, time.monotonic()), "scene")

    def _on_pool(self, msg) -> None:
        token = getattr(msg, "scene_token", "") or "<empty>"
        try:
            pool = mapping.msg_to_pool(msg)
        except Exception as exc:
            self.totals.bad_messages += 1
            self.counts["pools"].skip("bad message")
            lifecycle.log_bad_request(self, f"skipping bad candidate pool message for scene {token!r}", exc)
            return
        waiting = self._scenes.pop(pool.scene_token, None)
        if waiting is not None:
            scene_msg, scene, _ = waiting
            self._pair(scene_msg, scene, msg, pool)
            return
        self._remember(self._pools, pool.scene_token, (msg, pool, time.monotonic()), "pool")

    def _remember(self, store: OrderedDict, token: str, item, what: str) -> None:
        if token in store:
            self.get_logger().warning(f"second {what} for scene {token!r}: keeping the newer one")
        store[token] = item
        store.move_to_end(token)
        while len(store) > self.params.buffer:
            old, _ = store.popitem(last=False)
            self._unmatched(what, old, f"no partner among the last {self.params.buffer}")

    def _unmatched(self, what: str, token: str, why: str) -> None:
        """Count and warn a scene or pool dropped without its partner."""
        self.totals.unmatched += 1
        self.counts[f"{what}s"].skip(f"unmatched: {why.split(' (')[0]}")
        self.get_logger().warning(f"dropping unmatched {what} for scene {token!r} ({why}; "
                                  f"{self.totals.unmatched} unmatched so far)")

    def _expire_unmatched(self, now: float) -> None:
        """Drop the scenes and pools whose partner has not come within ``pair_timeout_s``."""
        timeout_s = self.params.pair_timeout_s
        if not timeout_s:
            return
        for what, store in (("scene", self._scenes), ("pool", self._pools)):
            while store and now - next(iter(store.values()))[2] > timeout_s:
                token, _ = store.popitem(last=False)
                self._unmatched(what, token, f"no partner within pair_timeout_s = {timeout_s:g} s")

    def _pair(self, scene_msg, scene, pool_msg, pool: CandidatePool) -> None:
        if self._finished:
            return
        try:  # paired by token already; the check keeps a pool of another scene out whatever the pairing
            check_pool_matches(scene, pool)
        except SceneValidationError as exc:
            self.totals.failed += 1
            lifecycle.log_bad_request(self, "not inspecting a pair", exc)
            return
        self.counts["scenes"].add("paired")
        self.counts["pools"].add("paired")
        self._queue.append(Pair(pool.scene_token, scene.previous_token, scene_msg, pool_msg, pool,
                                scene.human_trajectory))

    # -- service calls --------------------------------------------------------------------------------

    def _dispatch(self) -> None:
        """Timer: time out stale calls, then send queued pairs while services are up and slots free."""
        now = time.monotonic()
        self._expire_unmatched(now)
        for pair in list(self._in_flight):
            if now - pair.sent_at > self.params.service_timeout_s:
                for client, future in ((self.label_client, pair.label_future), (self.rungs_client, pair.rungs_future)):
                    if not future.done():
                        client.remove_pending_request(future)
                self._fail(pair, f"no answer within service_timeout_s = {self.params.service_timeout_s:g} s")
        if not self._queue or self._finished:
            return
        if not (self.label_client.service_is_ready() and self.rungs_client.service_is_ready()):
            if self._services_ready:
                self.get_logger().warning("label/rung services went away; holding scenes until they are back")
            elif not self._warned_wait and now - self._start > 5.0:
                self.get_logger().warning(f"{len(self._queue)} scene(s) waiting for the label/rung services")
                self._warned_wait = True
            self._services_ready = False
            return
        if not self._services_ready:
            self.get_logger().info("label/rung services ready")
            self._services_ready = True
        busy = {p.token for p in self._in_flight} | {p.token for p in self._queue}
        for pair in list(self._queue):
            if len(self._in_flight) >= self.params.max_in_flight:
                break
            if pair.previous_token and pair.previous_token in busy and pair.previous_token != pair.token:
                continue  # its previous frame is still being labeled: its rollout feeds EC
            self._queue.remove(pair)
            self._send(pair)

    def _send(self, pair: Pair) -> None:
        request = LabelCandidates.Request()
        request.scene = pair.scene_msg
        request.trajectories = list(pair.pool_msg.trajectories)
        previous = self._previous.get(pair.previous_token) if pair.previous_token else None
        if previous is not None:
            request.previous_states = np.ascontiguousarray(previous, np.float64).ravel()
            pair.used_previous = True
        rungs_request = GenerateRungs.Request()
        rungs_request.scene = pair.scene_msg
        rungs_request.pool = pair.pool_msg
        rungs_request.designs = list(self.designs)
        pair.sent_at = time.monotonic()
        pair.label_future = self.label_client.call_async(request)
        pair.rungs_future = self.rungs_client.call_async(rungs_request)
        self._in_flight.append(pair)
        pair.label_future.add_done_callback(lambda _f, p=pair: self._maybe_finish(p))
        pair.rungs_future.add_done_callback(lambda _f, p=pair: self._maybe_finish(p))

    def _fail(self, pair: Pair, why: str) -> None:
        if pair in self._in_flight:
            self._in_flight.remove(pair)
        self.totals.failed += 1
        self.get_logger().warning(f"scene {pair.token!r}: not inspected: {why}")

    def _maybe_finish(self, pair: Pair) -> None:
        """Done callback of either call: once both answered, summarise the scene."""
        if pair not in self._in_flight or not (pair.label_future.done() and pair.rungs_future.done()):
            return
        try:
            labels, rungs = pair.label_future.result(), pair.rungs_future.result()
        except Exception as exc:  # noqa: BLE001 - a failed call is logged, the node keeps going
            self._fail(pair, f"service call raised {type(exc).__name__}: {exc}")
            return
        if labels is None or rungs is None:
            self._fail(pair, "service call was cancelled")
            return
        if not labels.success:
            self._fail(pair, f"label_candidates rejected the request: {labels.message}")
            return
        if not rungs.success:
            self._fail(pair, f"generate_rungs rejected the request: {rungs.message}")
            return
        try:
            self._record(pair, labels, rungs)
        except Exception as exc:  # noqa: BLE001 - e.g. an answer of the wrong size
            self._fail(pair, f"unusable answer: {type(exc).__name__}: {exc}")
            return
        self._in_flight.remove(pair)

    # -- per-scene statistics -------------------------------------------------------------------------

    def _record(self, pair: Pair, labels, rungs) -> None:
        n = len(pair.pool)
        if len(labels.scores) != n:
            raise ValueError(f"{len(labels.scores)} scores for a pool of {n}")
        scores = PoolLabels.from_msgs(labels.scores)
        states = np.asarray(labels.simulated_states, np.float64)
        if states.size != n * SIM_STEPS * STATE_DIM:
            raise ValueError(f"{states.size} simulated state values, expected {n}*{SIM_STEPS}*{STATE_DIM}")
        pick = int(np.argmax(pair.pool.planner_scores))  # the own pick, as PoolStats.add picks it
        self._previous[pair.token] = states.reshape(n, SIM_STEPS, STATE_DIM)[pick].copy()
        while len(self._previous) > PREVIOUS_KEPT:
            self._previous.popitem(last=False)
        per_design: dict[str, list[int]] = {}
        for rung in rungs.rungs:
            counts = per_design.setdefault(rung.design, [0, 0])
            counts[1 if rung.masked else 0] += 1
            total = self.totals.rungs.setdefault(rung.design, {"emitted": 0, "masked": 0, "masked_reasons": {}})
            if rung.masked:
                total["masked"] += 1
                reasons = total["masked_reasons"]
                reasons[rung.reason] = reasons.get(rung.reason, 0) + 1
            else:
                total["emitted"] += 1
        t, stats = self.totals, self.totals.pool
        nc_before, dac_before = stats.nc_fail, stats.dac_fail
        stats.add(pair.pool, scores, pair.human_trajectory, None)
        # this scene's figures, as PoolStats counted them (an undefined EPDMS counts as 0)
        own, best = float(stats.own_pick[-1]), float(stats.best[-1])
        nc_fail, dac_fail = stats.nc_fail - nc_before, stats.dac_fail - dac_before
        t.inspected += 1
        t.scenes.append({
            "token": pair.token, "planner": pair.pool.planner, "pool_size": n, "own_pick": pick,
            "own_pick_epdms": own, "best_of_n_epdms": best,
            "nc_fail": nc_fail, "dac_fail": dac_fail,
            "ec_from_previous": pair.used_previous,
            "rungs": {d: {"emitted": c[0], "masked": c[1]} for d, c in per_design.items()},
            "epdms": [_finite_or_none(v) for v in scores.epdms],
        })
        rung_text = " ".join(f"{d} {c[0]}/{c[1]}" for d, c in per_design.items()) or "none"
        print(f"scene {t.inspected} {pair.token}: pool {n} ({pair.pool.planner})  own pick EPDMS {own:.3f}  "
              f"best-of-{n} {best:.3f}  fail NC {nc_fail / n:.0%} DAC {dac_fail / n:.0%}  "
              f"rungs {rung_text} (emitted/masked)", flush=True)

    # -- stopping -------------------------------------------------------------------------------------

    def done(self) -> bool:
        handled = self.totals.inspected + self.totals.failed
        expect, timeout_s = self.params.expect, self.params.timeout_s
        if expect and handled >= expect:
            self._finished = True
            self.exit_code = 0 if self.totals.inspected >= expect else 1
            return True
        if timeout_s and time.monotonic() - self._start > timeout_s:
            self._finished = True
            print(f"timeout after {timeout_s:g} s: inspected {self.totals.inspected}"
                  f"/{expect or '?'} scenes", flush=True)
            self.exit_code = 1 if expect and self.totals.inspected < expect else 0
            return True
        return False

    def report(self) -> dict:
        """Print the totals (and write ``summary_json``) once; returns the summary."""
        summary = self.totals.summary()
        if self._reported:
            return summary
        self._reported = True
        summary["expect"] = self.params.expect
        summary["pending"] = len(self._queue) + len(self._in_flight) + len(self._scenes) + len(self._pools)
        summary["unpaired_at_exit"] = {"scenes": len(self._scenes), "pools": len(self._pools)}
        self.totals.dropped.update({k: c.total_dropped for k, c in self.counts.items()})
        summary["dropped"] = dict(self.totals.dropped)

        def fmt(value):
            return "n/a" if value is None else f"{value:.3f}"

        print(f"totals: {summary['scenes']} scenes inspected, {summary['failed']} failed, "
              f"{summary['bad_messages']} bad messages, {summary['unmatched']} unmatched, "
              f"dropped {summary['dropped']['scenes']} scenes + {summary['dropped']['pools']} pools, "
              f"{summary['pending']} pending; "
              f"{summary['proposals']} proposals, own pick EPDMS {fmt(summary['own_pick_epdms'])}, "
              f"best-of-N {fmt(summary['best_of_n_epdms'])}, fail NC {fmt(summary['nc_fail_rate'])} "
              f"DAC {fmt(summary['dac_fail_rate'])}", flush=True)
        for design, counts in summary["rungs"].items():
            reasons = ", ".join(f"{r or '?'} {n}" for r, n in sorted(counts["masked_reasons"].items()))
            print(f"totals: rungs {design}: {counts['emitted']} emitted, {counts['masked']} masked"
                  + (f" ({reasons})" if reasons else ""), flush=True)
        if self.params.summary_json:
            path = Path(self.params.summary_json)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json_text(summary, indent=1) + "\n", encoding="utf-8")
                print(f"totals: written to {path}", flush=True)
            except OSError as exc:
                self.get_logger().error(f"cannot write summary_json {path}: {exc}")
        return summary

    def destroy_node(self):
        if hasattr(self, "totals"):  # not when the constructor failed
            self.report()  # also on Ctrl-C: run_node always destroys the node
        return super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return lifecycle.run_node(PoolInspectorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
