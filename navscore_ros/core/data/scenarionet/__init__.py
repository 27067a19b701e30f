"""Import real recorded scenes from ScenarioNet scenario descriptions into navscore scenes.

ScenarioNet (metadriverse/scenarionet) converts nuScenes, nuPlan, Waymo, Argoverse 2 and Lyft into one
pickled dict per scenario ("ScenarioDescription"): ``metadata`` (``sdc_id``, ``ts`` at 10 Hz, ...),
``tracks[id]`` (``type`` and per-step ``state`` arrays in global metres), ``map_features[id]`` (``type``,
``polyline``, optionally ``polygon``) and ``dynamic_map_states`` (traffic lights). This package cuts such a
scenario into NAVSIM-style windows (every 0.5 s: 1.5 s history, 4 s future, ego frame = rear axle at t0) and converts
each into a :class:`~navscore_ros.core.scene.Scene`. One job per module:

- :mod:`.reading`: file discovery, restricted unpickling (:mod:`navscore_ros.core.data.safe_pickle`), the
  SDC's raw record, and the shared :class:`ScenarioNetError`, :class:`SkippedItem`, :class:`ImportOptions`;
- :mod:`.ego_point`: which SDC point a source's positions are (rear axle or box centre), with the slip
  regression that measures it;
- :mod:`.maps`: map features -> drivable area, lanes / lane connectors, intersection areas, lane graph, route
  matching, traffic lights, and the per-window map in the ego frame;
- :mod:`.scenes`: SDC track + agents + windows -> :class:`Scene` (:func:`convert_scenario`,
  :func:`scenario_to_scenes`);
- :mod:`.importer`: many files -> one scene bag (:func:`import_scenarionet`, :func:`regenerate_bag`) and
  the command line (:func:`main`, run by ``python -m navscore_ros.core.data.scenarionet``).

Bad input raises :class:`ScenarioNetError` naming the file, the window and the field. :func:`import_scenarionet`
(batch) skips the bad file or window, counts it and returns an :class:`ImportReport` listing every skip.
This module re-exports the public API; import from here.
"""

from navscore_ros.core.data.scenarionet.importer import (
    ImportReport,
    import_scenarionet,
    iter_import,
    main,
    regenerate_bag,
)
from navscore_ros.core.data.scenarionet.maps import RED_LIGHT_STATES, build_map, match_lanes
from navscore_ros.core.data.scenarionet.reading import (
    DEFAULT_OPTIONS,
    ImportOptions,
    ScenarioNetError,
    SkippedItem,
    iter_scenario_files,
    load_scenario,
    sdc_box_size,
)
from navscore_ros.core.data.scenarionet.scenes import (
    FUTURE_OFFSETS,
    FUTURE_STEPS,
    HISTORY_OFFSETS,
    HISTORY_STEPS,
    PACIFICA_REAR_AXLE_FRACTION,
    TYPE_MAP,
    convert_scenario,
    scenario_to_scenes,
)

__all__ = [
    "DEFAULT_OPTIONS",
    "FUTURE_OFFSETS",
    "FUTURE_STEPS",
    "HISTORY_OFFSETS",
    "HISTORY_STEPS",
    "PACIFICA_REAR_AXLE_FRACTION",
    "RED_LIGHT_STATES",
    "TYPE_MAP",
    "ImportOptions",
    "ImportReport",
    "ScenarioNetError",
    "SkippedItem",
    "build_map",
    "convert_scenario",
    "import_scenarionet",
    "iter_import",
    "iter_scenario_files",
    "load_scenario",
    "main",
    "match_lanes",
    "regenerate_bag",
    "scenario_to_scenes",
    "sdc_box_size",
]
