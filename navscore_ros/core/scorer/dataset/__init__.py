"""The scorer's training / evaluation set: a frozen planner's pools (+ rungs), labeled, sharded by log.

For every scene the frozen planner's pool (N candidates, its own scores, its context tokens T x D) is
labeled with ``labeling.label`` and, per *design*, extra rows are added from ``generate_rungs`` (only
emitted rungs become rows). One :class:`~navscore_ros.core.context.SceneContext` per scene serves both.

Designs and the extra-row sources they hold (``SOURCES`` indexes ``extra_source``):

==============  ===============================================================================
none            no extra rows (the plain scorer)
lateral         ("lateral",)
longitudinal    ("longitudinal",)
both            ("lateral", "longitudinal")
random          ("random_lateral", "random_longitudinal"): the random baseline, matched per scene and
                per design to the number of rungs the designed families emit (solved, not stored)
all             all four (the experiment runner builds this once; the trainer picks sources by name)
==============  ===============================================================================

EC (two-frame extended comfort). Scenes of one log are processed in time order; a scene's previous
scene is the one whose token is its ``previous_token`` (same log, not skipped). ``pool_ec_pairs[s, i, j]``
is EC of candidate i had the previous scene's candidate j been deployed (``extended_comfort_pairs`` on
the simulated states of both pools); NaN without a previous scene. The EC *label* (the documented
training reference) is EC against the previous scene's **planner own pick** (argmax of its planner
scores): ``pool_labels[s, :, EC] = pool_ec_pairs[s, :, own_prev]``, and extra rows get EC of their
states against the same states. ``pool_epdms`` is ``metric.epdms_score`` of the stored (filtered)
columns, i.e. with that EC (the /14 form where EC is NaN).

Pool trajectories are rounded to float32 (the stored precision) before labeling, so the stored labels are
exactly ``label(ctx, pool_traj)``; for the built-in planners (float32 models) this changes nothing.

On disk (``OUT``)::

    OUT/manifest.json          what was built from what (rewritten atomically after every shard)
    OUT/shards/<log>.npz       one per log, arrays below (np.savez, written to a temp file + os.replace)
    OUT/shards/<log>.json      sidecar: key, sha256 of the npz, counts, error lines, seconds

Shard arrays (S scenes in time order, R extra rows; bad scenes are absent):
``token, log_name, previous_token`` (S,) str; ``timestamp_us`` (S,) int64; ``previous`` (S,) int32 (index
in the shard, -1 none); ``context`` (S, T, D) float16; ``pool_traj`` (S, N, 8, 3), ``pool_planner_scores``
(S, N), ``pool_labels`` (S, N, 9) (SUBSCORES order), ``pool_epdms`` (S, N), ``pool_ec_pairs`` (S, N, N),
``pool_exact`` (S, N, 9) (the components decidable at t0, ``scorer/exact.py``: DAC, DDC, EP, LK, HC; NaN
elsewhere; what ``scorer_node`` computes for the same pool), ``human_traj`` (S, 8, 3) (NaN when the scene has none) float32; ``extra_scene`` (R,) int32,
``extra_source`` (R,) int8, ``extra_index`` (R,) int8 (rung k), ``extra_traj`` (R, 8, 3), ``extra_labels``
(R, 9), ``extra_target, extra_achieved, extra_delta`` (R,) float32 (target NaN for random rows).

A log's *build key* (sidecar and manifest) is a sha256 over the format, planner name + checkpoint sha256,
design, metric version, reference-planner version, rung-config sha256 and, per scene in time order, its
``scene_checksum`` + token + previous token + human trajectory + ego status (history, command) +
timestamp. Re-running a build skips every shard whose sidecar key equals the recomputed key and whose
npz still has the recorded sha256.

Modules (the public API is re-exported here; a test that patches a function patches it in its module,
e.g. ``dataset.worker.cached_planner``):

==============  ===============================================================================
``format``      the format's names (FORMAT, SOURCES, DESIGN_SOURCES, the array names), DatasetError,
                the hashes (file, bag, rung config, a log's build key), shard / manifest / sidecar files
``worker``      :func:`build_log` (one log's shard arrays: pools, rungs, EC pairs) and the task a build
                worker runs (:class:`PlannerSpec`, :class:`LogTask`, :func:`run_log_task`)
``builder``     :func:`build_dataset`, the parallel builder: the parent reads the bags, decides which
                shards are valid / missing / damaged / stale, and writes every file; workers only
                compute, so a Ray cluster needs no write access
``data``        :class:`ScorerData`; :func:`arrays_to_data` (e.g. :func:`build_log` results, the
                in-memory path for evaluation) and :func:`load_dataset` (every shard verified)
``info``        :func:`inspect_dataset` and :func:`label_rates` (``navscore dataset info``)
``manifest``    :class:`Manifest` (``manifest.json`` as a type, one :class:`ShardEntry` per shard) and
                :func:`load_manifest` (the manifest of a dataset directory, typed)
==============  ===============================================================================
"""

from navscore_ros.core.scorer.dataset.builder import BuildReport, build_dataset, group_by_log, read_bags, shard_status
from navscore_ros.core.scorer.dataset.data import ScorerData, arrays_to_data, load_dataset
from navscore_ros.core.scorer.dataset.format import (
    ARRAYS,
    DESIGN_SOURCES,
    DESIGNS,
    EXTRA_ARRAYS,
    FORMAT,
    MANIFEST,
    SCENE_ARRAYS,
    SHARDS_DIR,
    SOURCES,
    DatasetError,
    bag_sha256,
    design_sources,
    empty_arrays,
    file_sha256,
    log_key,
    read_manifest,
    read_shard,
    rung_config_dict,
    rung_config_sha256,
    shard_name,
    write_shard,
)
from navscore_ros.core.scorer.dataset.info import inspect_dataset, label_rates
from navscore_ros.core.scorer.dataset.manifest import Manifest, SceneBag, ShardEntry, load_manifest
from navscore_ros.core.scorer.dataset.worker import (
    LogResult,
    LogTask,
    PlannerSpec,
    build_log,
    cached_planner,
    run_log_task,
)

__all__ = [
    "ARRAYS", "DESIGNS", "DESIGN_SOURCES", "EXTRA_ARRAYS", "FORMAT", "MANIFEST", "SCENE_ARRAYS", "SHARDS_DIR",
    "SOURCES", "BuildReport", "DatasetError", "LogResult", "LogTask", "Manifest", "PlannerSpec", "SceneBag",
    "ScorerData", "ShardEntry",
    "arrays_to_data", "bag_sha256", "build_dataset", "build_log", "cached_planner", "design_sources",
    "empty_arrays", "file_sha256", "group_by_log", "inspect_dataset", "label_rates", "load_dataset", "load_manifest", "log_key",
    "read_bags", "read_manifest", "read_shard", "rung_config_dict", "rung_config_sha256", "run_log_task",
    "shard_name", "shard_status", "write_shard",
]
