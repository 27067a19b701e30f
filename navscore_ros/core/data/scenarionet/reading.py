"""Reading ScenarioNet scenario files: discovery, restricted unpickling, raw-record access, errors.

This module owns the input side of the importer and the vocabulary every stage shares:

- :class:`ScenarioNetError` (bad input, naming file, scene/window and field) and :class:`SkippedItem`
  (one file or window a conversion skipped, and why);
- :class:`ImportOptions`, the knobs of the conversion (read by :mod:`.maps` and :mod:`.scenes`), and
  :data:`DEFAULT_OPTIONS`;
- :func:`iter_scenario_files` (files and directories -> ``*.pkl`` paths) and :func:`load_scenario` (one
  pickle through :func:`navscore_ros.core.data.safe_pickle.load_restricted`, top-level layout checked);
- the SDC's raw record: :func:`sdc_track` and :func:`sdc_box_size`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navscore_ros.core.data.safe_pickle import CorruptPickleError, UnsafePickleError, load_restricted


class ScenarioNetError(ValueError):
    """A scenario file, scenario or window cannot be imported; the message names file, scene and field."""

    def __init__(self, source: str, item: str, field_name: str, problem: str):
        self.source = source
        self.item = item
        self.field = field_name
        self.problem = problem
        super().__init__(f"{source}: {item}: field {field_name!r}: {problem}")


@dataclass(frozen=True)
class SkippedItem:
    """One file or window a batch import skipped, and why."""

    source: str
    item: str
    reason: str


@dataclass(frozen=True)
class ImportOptions:
    """Knobs of the conversion (defaults reproduce the shipped ``bags/nuscenes_mini``)."""

    stride_s: float = 0.5  # NAVSIM's 2 Hz frames: every window has the previous one (EC)
    split: str = "test"
    ego_reference: str = "auto"  # auto | rear_axle | center: which SDC point the positions are (ego_point)
    map_radius_m: float | None = None  # half-size of the ego-aligned map square; None: the horizon's reach
    map_radius_min_m: float = 60.0  # bounds of that reach (NAVSIM queries a 200 m x 200 m map: 100)
    map_radius_max_m: float = 100.0
    connector_half_width: float = 1.75  # buffer of connector centerlines [m]
    junction_min_lanes: int = 2  # junction lanes (connectors) a cluster needs to be an intersection
    rear_axle_to_center: float | None = None  # None: PACIFICA_REAR_AXLE_FRACTION x SDC length
    route_ahead_m: float = 120.0  # extend the centerline past the log end along successor lanes
    max_match_heading: float = math.radians(60.0)
    simplify_tol_m: float = 0.05  # shapely simplify tolerance for stored polygons


#: The default options (a frozen instance, shared as the default argument of the conversion functions).
DEFAULT_OPTIONS = ImportOptions()


def load_scenario(path: str | Path) -> dict:
    """Read one ScenarioNet pickle with the restricted unpickler and check its top-level layout."""
    source = str(path)
    try:
        data = load_restricted(path)
    except (UnsafePickleError, CorruptPickleError) as exc:
        raise ScenarioNetError(source, "file", "<pickle>", str(exc)) from None
    if not isinstance(data, dict):
        raise ScenarioNetError(source, "file", "<root>", f"expected a scenario dict, got {type(data).__name__}")
    for key in ("metadata", "tracks", "map_features"):
        if not isinstance(data.get(key), dict):
            raise ScenarioNetError(source, "file", key, "missing or not a dict: not a ScenarioNet scenario")
    return data


def iter_scenario_files(paths: Iterable[str | Path]) -> list[Path]:
    """Expand files and directories (``*.pkl`` inside, sorted; ScenarioNet's ``dataset_*.pkl`` indexes skipped)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(f for f in p.glob("*.pkl") if not f.name.startswith("dataset_"))
        else:
            out.append(p)
    return out


def sdc_box_size(scenario: dict, source: str = "<scenario>") -> tuple[float, float, float]:
    """(length, width, height) of the SDC. nuScenes swaps length and width: the longer one is the length."""
    state = sdc_track(scenario, source)["state"]
    valid = np.asarray(state["valid"]).astype(bool)
    dims = [float(np.asarray(state[k]).reshape(-1)[valid][0]) for k in ("length", "width", "height")]
    return max(dims[0], dims[1]), min(dims[0], dims[1]), dims[2]


def sdc_track(scenario: dict, source: str) -> dict:
    """The raw track of the scenario's SDC (``tracks[metadata.sdc_id]``); :class:`ScenarioNetError` if absent."""
    sid = str(scenario.get("id", scenario.get("metadata", {}).get("scenario_id", "?")))
    sdc_id = scenario.get("metadata", {}).get("sdc_id")
    if sdc_id is None:
        raise ScenarioNetError(source, f"scenario {sid}", "metadata.sdc_id", "missing: no SDC track named")
    track = scenario.get("tracks", {}).get(sdc_id)
    if track is None:
        raise ScenarioNetError(source, f"scenario {sid}", f"tracks[{sdc_id!r}]", "no SDC track in the scenario")
    return track
