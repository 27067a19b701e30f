"""The oracle: a deliberately plain second implementation of NAVSIM's simulation + EPDMS.

Written again from ``spec/epdms_navsim.md`` §1-5 with per-candidate and per-step Python loops,
shapely Polygon / Point / LineString objects and explicit matrices, plus a random scene / pool
generator. It is slow on purpose: it is the reference the fast path is checked against
(``tests/core/metric/test_oracle_epdms.py``, ``tests/core/test_fastpath_exactness.py``, the rung margins in
``tests/core/rungs/test_rung_margins_oracle.py``) and the baseline of ``navscore bench labeling``.

Independence is the point of it: it shares **no code** with the fast path (``navscore_ros.core.sim``,
``metric``, ``labeling``, ``reference``, ``rungs``, ``geometry``) and imports none of it; the only
package module it reads is the scene model ``navscore_ros.core.scene`` (the dataclasses both sides
take as input). A bug in a shared helper would otherwise show up identically on both sides and the
differential tests could not see it. Keep it that way: an oracle module must not import the fast path.

Modules:

- :mod:`.sim`: the simulator (``resample`` 8 waypoints -> 41 reference poses, ``fit_profiles``,
  ``simulate_one`` -> (41, 11) states) and the vehicle constants;
- :mod:`.metric`: the sub-metrics and ``label(scene, trajectories, reference, previous)``;
- :mod:`.scenes`: ``random_scene``, ``random_pool``, ``random_previous``, ``dense_pool`` (any scene, e.g. from a bag).

"""

from navscore_ros.core.oracle.metric import (
    FILTERABLE,
    KEYS,
    OracleScene,
    agent_polygon,
    comfort,
    ego_polygon,
    epdms,
    extended_comfort,
    label,
    score_proposal,
)
from navscore_ros.core.oracle.scenes import dense_pool, random_pool, random_previous, random_scene
from navscore_ros.core.oracle.sim import (
    CENTER_OFFSET,
    DT,
    FRONT_BUMPER,
    HALF_LENGTH,
    HALF_WIDTH,
    WHEEL_BASE,
    fit_profiles,
    resample,
    simulate_one,
    wrap,
)

__all__ = [
    "FILTERABLE", "KEYS", "OracleScene", "agent_polygon", "comfort", "ego_polygon", "epdms", "extended_comfort",
    "label", "score_proposal", "dense_pool", "random_pool", "random_previous", "random_scene", "CENTER_OFFSET", "DT",
    "FRONT_BUMPER", "HALF_LENGTH", "HALF_WIDTH", "WHEEL_BASE", "fit_profiles", "resample", "simulate_one", "wrap",
]
