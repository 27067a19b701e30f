"""Tests of the planners package core: featurisation, models, training, checkpoints, logged pools.

Scenes are built in code (tests/factories.py::make_scene: a straight or gently curved two-lane road with
traffic and the human driving along it), so these tests do not depend on the procedural generator.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navscore_ros.core.planners import PlannerCheckpointError, PlannerInputError
from navscore_ros.core.planners.config import PROFILES, PlannerConfig, profile_config
from navscore_ros.core.planners.encoder import features_to_tensors
from navscore_ros.core.planners.features import FeatureSpec, featurize
from navscore_ros.core.planners.learned import LearnedPlanner, build_model, load_planner, save_checkpoint
from navscore_ros.core.planners.logged import LoggedPoolPlanner, read_npz_pools, write_npz_pools
from navscore_ros.core.planners.train import fit_anchors, train_planner
from navscore_ros.core.scene import CandidatePool, MapLayers, MapPolygon, MapType, Scene
from tests.cliutil import last_json
from tests.factories import make_scene
from tests.scenes import build_scene, car, rect, straight_road, straight_trajectory

SMALL = FeatureSpec(max_agents=4, max_polygons=4, polygon_points=8, centerline_points=8)


def small_config(profile: str, **kw) -> PlannerConfig:
    n = PROFILES[profile].num_proposals
    base = dict(d_model=32, encoder_layers=1, heads=2, ffn=64, decoder_layers=1, epochs=2, batch_size=16,
                num_proposals=min(n, 6), features=SMALL.__dict__)
    base.update(kw)
    return profile_config(profile, base)


@pytest.fixture(scope="module")
def scenes() -> list[Scene]:
    return [make_scene(i) for i in range(48)]


# --- featurisation ---------------------------------------------------------------------------------

def test_featurize_shapes_masks_and_nearest_first(scenes):
    spec = FeatureSpec(max_agents=2, max_polygons=2)
    many = make_scene(3, n_agents=5)
    f = featurize([many, make_scene(4, n_agents=0)], spec)
    assert f.ego.shape == (2, spec.ego_dim) and f.route.shape == (2, spec.route_dim)
    assert f.agents.shape == (2, 2, spec.agent_dim) and f.polygons.shape == (2, 2, spec.polygon_dim)
    assert f.agents_mask.tolist() == [[True, True], [False, False]]
    assert not f.agents[1].any()  # padded slots are zeros
    dist = np.hypot(*many.agents.states[:, 0, :2].T)
    kept = f.agents[0, :, 8] * spec.pos_scale  # the distance column
    np.testing.assert_allclose(kept, np.sort(dist)[:2], rtol=1e-5)
    # the two nearest polygons are the ones containing the ego (road, lane), not the connector 60 m ahead
    types = f.polygons[0, :, 2 * spec.polygon_points:2 * spec.polygon_points + len(MapType)].argmax(1)
    assert sorted(types.tolist()) == [int(MapType.ROADBLOCK), int(MapType.LANE)]


def test_featurize_red_light_route_flags_and_centerline():
    spec = FeatureSpec()
    red, green = featurize([make_scene(5, red=True), make_scene(5, red=False)], spec).polygons
    base = 2 * spec.polygon_points + len(MapType)
    conn_row = int(np.flatnonzero(red[:, 2 * spec.polygon_points + int(MapType.LANE_CONNECTOR)])[0])
    assert red[conn_row, base] == 1.0 and red[conn_row, base + 1] == 1.0  # on route, red at t0
    assert green[conn_row, base + 1] == 0.0
    scene = make_scene(6)
    route = featurize([scene], spec).route[0].reshape(-1, 2) * spec.pos_scale
    # the route token starts centerline_back m behind the ego's projection and goes ahead along the route
    assert route[0, 0] == pytest.approx(-spec.centerline_back, abs=0.5)
    assert np.all(np.diff(route[:, 0]) > 0)


def test_featurize_rejects_empty_batch():
    with pytest.raises(ValueError, match="empty batch"):
        featurize([])


# --- models, determinism -------------------------------------------------------------------------

def untrained(profile: str, scenes, **kw) -> LearnedPlanner:
    cfg = small_config(profile, **kw)
    humans = np.stack([s.human_trajectory for s in scenes])
    anchors, std = fit_anchors(humans, cfg.num_proposals, cfg.seed)
    torch.manual_seed(0)
    return LearnedPlanner(build_model(cfg, anchors, std), cfg)


@pytest.mark.parametrize("profile", ["dd20", "mf8"])
def test_pool_shapes_and_deterministic_noise(profile, scenes):
    planner = untrained(profile, scenes, num_proposals=5, d_model=24)
    pools = planner.propose_batch(scenes[:6], batch_size=4)
    assert [p.scene_token for p in pools] == [s.token for s in scenes[:6]]
    for pool in pools:
        assert isinstance(pool, CandidatePool) and pool.planner == profile
        assert pool.trajectories.shape == (5, 8, 3)
        assert pool.context.shape == (SMALL.num_tokens, 24) and pool.context.dtype == np.float32
        np.testing.assert_allclose(pool.planner_scores.sum(), 1.0, rtol=1e-5)
    again = planner.propose(scenes[2])
    np.testing.assert_allclose(again.trajectories, pools[2].trajectories, atol=1e-4)
    np.testing.assert_allclose(again.context, pools[2].context, atol=1e-4)
    # the same scene content under another token draws other noise -> another pool
    renamed = make_scene(2, token="another-token")
    assert not np.allclose(planner.propose(renamed).trajectories, again.trajectories, atol=1e-4)
    # padded context slots are exact zeros (the scene has 2 agents of 4 slots)
    assert not pools[0].context[2 + 2:2 + 4].any()


def test_smooth_noise_keeps_unit_variance_but_is_one_smooth_curve():
    from navscore_ros.core.planners.noise import noise_basis, poses_from_coefficients, smooth_basis

    rng = torch.Generator().manual_seed(0)
    smooth, pose = noise_basis("smooth", 3), noise_basis("pose", 3)
    assert tuple(smooth.shape) == (8, 3) and tuple(pose.shape) == (8, 8)
    noise_s = poses_from_coefficients(smooth, torch.randn(4000, 5, 3, 3, generator=rng)).reshape(-1, 8, 3)
    noise_p = poses_from_coefficients(pose, torch.randn(4000, 5, 8, 3, generator=rng)).reshape(-1, 8, 3)
    for noise in (noise_s, noise_p):  # each pose keeps unit variance either way
        np.testing.assert_allclose(noise.std(0).numpy(), 1.0, atol=0.03)
    # ... but smooth noise is strongly correlated from pose to pose and barely bends (2nd differences)
    corr = np.corrcoef(noise_s[:, 3, 0].numpy(), noise_s[:, 4, 0].numpy())[0, 1]
    assert corr > 0.95
    second = lambda n: (n[:, 2:] - 2 * n[:, 1:-1] + n[:, :-2]).std().item()  # noqa: E731
    assert second(noise_s) < 0.15 * second(noise_p)
    assert np.allclose(np.linalg.norm(smooth_basis(4), axis=1), 1.0)
    with pytest.raises(ValueError, match="noise_basis"):
        noise_basis("white", 3)
    with pytest.raises(ValueError, match="noise_order"):
        smooth_basis(0)


@pytest.mark.parametrize("profile", ["dd20", "mf8"])
def test_smooth_noise_moves_each_proposal_along_a_smooth_curve(profile, scenes):
    """Untrained (zero-initialised residual) models: the noise alone moves each proposal off its anchor.
    With the smooth basis the displacement's second differences are small; per-pose noise zigzags."""
    def displacement_bend(basis: str) -> float:
        planner = untrained(profile, scenes, noise_basis=basis, noise_scale=1.0)
        feats = features_to_tensors(featurize(scenes[:8], planner.cfg.features))
        shape = planner.model.noise_shape(8)
        with torch.no_grad():
            noisy = planner.model(feats, torch.randn(shape, generator=torch.Generator().manual_seed(1)))[0]
            clean = planner.model(feats, torch.zeros(shape))[0]
        d = (noisy - clean)[..., :2]
        bend = (d[:, :, 2:] - 2 * d[:, :, 1:-1] + d[:, :, :-2]).abs().mean()
        return float(bend / d.abs().mean())

    assert displacement_bend("smooth") < 0.3 * displacement_bend("pose")


def test_fit_anchors_orders_clusters_and_floors_std(scenes):
    humans = np.stack([s.human_trajectory for s in scenes])
    anchors, std = fit_anchors(humans, 6, seed=1)
    assert anchors.shape == std.shape == (6, 8, 3)
    assert np.all(np.diff(anchors[:, -1, 0]) >= 0)  # slow -> fast
    assert std.min() >= 0.05 - 1e-7
    again, _ = fit_anchors(humans, 6, seed=1)
    np.testing.assert_array_equal(anchors, again)
    with pytest.raises(ValueError, match="cannot make 60 anchors"):
        fit_anchors(humans, 60, seed=1)


@pytest.mark.parametrize("profile", ["dd20", "mf8"])
def test_training_lowers_loss_and_pulls_pools_to_the_human(profile, scenes):
    cfg = small_config(profile, epochs=12, lr=3e-3)
    planner, stats = train_planner(scenes, cfg, log=lambda _msg: None)
    losses = [e["loss"] for e in stats["epochs"]]
    assert losses[-1] < 0.85 * losses[0]
    before = untrained(profile, scenes).propose_batch(scenes)
    humans = np.stack([s.human_trajectory for s in scenes])

    def min_ade(pools):
        return np.mean([np.linalg.norm(p.trajectories[..., :2] - h[None, :, :2], axis=-1).mean(1).min()
                        for p, h in zip(pools, humans, strict=False)])

    assert stats["train_pool_quality"]["min_ade_m"] < min_ade(before)
    assert len(stats["data_hash"]) == 64 and stats["num_scenes"] == len(scenes)


# --- checkpoints ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def saved(tmp_path_factory, scenes):
    planner = untrained("mf8", scenes)
    path = tmp_path_factory.mktemp("ckpt") / "mf8.pt"
    save_checkpoint(path, planner.model, planner.cfg, {"note": "test"})
    return path, planner


def test_checkpoint_roundtrip_gives_the_same_pools(saved, scenes):
    path, planner = saved
    loaded = load_planner(path, "mf8")
    assert loaded.meta == {"note": "test"} and loaded.cfg == planner.cfg
    a, b = planner.propose(scenes[0]), loaded.propose(scenes[0])
    np.testing.assert_allclose(a.trajectories, b.trajectories, atol=1e-6)


def test_checkpoint_stores_parameters_in_float16_and_buffers_exactly(scenes, tmp_path):
    planner = untrained("mf8", scenes)
    torch.manual_seed(1)
    with torch.no_grad():  # make the output depend on every weight (the last layer starts at zero)
        planner.model.velocity[-1].weight.normal_(0.0, 0.05)
    path = tmp_path / "mf8.pt"
    save_checkpoint(path, planner.model, planner.cfg, {})
    stored = torch.load(path, map_location="cpu", weights_only=True)["state_dict"]
    params = {name for name, _ in planner.model.named_parameters()}
    assert params and all(stored[k].dtype == torch.float16 for k in params)
    for k, v in planner.model.state_dict().items():
        if k not in params:  # anchors, scales, noise std: bit-exact
            assert torch.equal(stored[k], v), k
    a, b = planner.propose(scenes[0]), load_planner(path, "mf8").propose(scenes[0])
    assert not np.array_equal(a.trajectories, b.trajectories)  # the rounding is real ...
    np.testing.assert_allclose(a.trajectories, b.trajectories, atol=0.05)  # ... and centimetre-small


def test_checkpoint_errors_are_clear(saved, tmp_path):
    path, _ = saved
    with pytest.raises(PlannerCheckpointError, match="not found"):
        load_planner(tmp_path / "missing.pt", "dd20")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(PlannerCheckpointError, match="corrupt"):
        load_planner(corrupt, "mf8")
    with pytest.raises(PlannerCheckpointError, match="holds profile 'mf8', not the requested 'dd20'"):
        load_planner(path, "dd20")
    payload = torch.load(path, weights_only=True)
    payload["config"]["d_model"] = 40  # weights no longer fit the config
    bad_shapes = tmp_path / "shapes.pt"
    torch.save(payload, bad_shapes)
    with pytest.raises(PlannerCheckpointError, match="does not fit"):
        load_planner(bad_shapes, "mf8")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(PlannerCheckpointError, match="format"):
        load_planner(tmp_path / "other.pt")
    assert issubclass(PlannerCheckpointError, ValueError)


def test_bad_scene_input_names_the_problem(saved):
    _, planner = saved
    with pytest.raises(PlannerInputError, match="expected a Scene"):
        planner.propose_batch(["not a scene"])


def test_profile_config_rejects_unknown_keys():
    with pytest.raises(ValueError, match="planner config: unknown key 'no_such_key'"):
        profile_config("dd20", {"no_such_key": 1})
    with pytest.raises(ValueError, match="unknown planner profile"):
        profile_config("dd21")


# --- logged pools --------------------------------------------------------------------------------

def fake_real_pools(scenes, planner="diffusiondrive", n=20, d=256) -> list[CandidatePool]:
    rng = np.random.default_rng(0)
    return [CandidatePool(s.token, planner, s.human_trajectory[None] + rng.normal(0, 0.3, (n, 8, 3)),
                          rng.random(n), rng.normal(size=(10, d)).astype(np.float32)) for s in scenes]


def test_logged_pool_planner_from_npz(tmp_path, scenes):
    pools = fake_real_pools(scenes[:5])
    dump = tmp_path / "dd.npz"
    write_npz_pools(dump, pools)
    logged = LoggedPoolPlanner.from_npz(dump)
    assert logged.name == "diffusiondrive" and logged.num_proposals == 20 and logged.context_dim == 256
    got = logged.propose(scenes[3])
    np.testing.assert_array_equal(got.trajectories, pools[3].trajectories)
    np.testing.assert_array_equal(got.context, pools[3].context)
    with pytest.raises(PlannerInputError, match=f"no recorded pool .* for scene '{scenes[9].token}'"):
        logged.propose(scenes[9])


def test_logged_pool_planner_rejects_bad_dumps(tmp_path, scenes):
    pools = fake_real_pools(scenes[:3])
    with pytest.raises(PlannerInputError, match="several planners"):
        LoggedPoolPlanner(pools + fake_real_pools(scenes[:3], planner="meanfuser", n=8, d=128))
    assert LoggedPoolPlanner(pools + fake_real_pools(scenes[:3], "meanfuser", 8, 128), "meanfuser").num_proposals == 8
    with pytest.raises(PlannerInputError, match="two pools"):
        LoggedPoolPlanner(pools + pools[:1])
    dump = tmp_path / "bad.npz"
    trajs = np.stack([p.trajectories for p in pools])
    trajs[1, 4, 2, 0] = np.nan
    np.savez(dump, scene_tokens=np.array([p.scene_token for p in pools]), trajectories=trajs,
             planner_scores=np.ones((3, 20)), context=np.zeros((3, 10, 256), np.float32))
    with pytest.raises(PlannerInputError, match=rf"{scenes[1].token}.*pool.trajectories\[4\].*non-finite"):
        read_npz_pools(dump)
    np.savez(dump, scene_tokens=np.array(["a"]), trajectories=trajs[:1])
    with pytest.raises(PlannerInputError, match="missing arrays"):
        read_npz_pools(dump)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(PlannerCheckpointError, match="cannot be read"):
        read_npz_pools(tmp_path / "junk.npz")


# --- CLI -----------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def scene_bag(tmp_path_factory, scenes):
    from navscore_ros.core.data.bags import write_scenes

    bag = tmp_path_factory.mktemp("bags") / "train"
    write_scenes(bag, scenes[:32])
    return bag


def test_cli_train_planner_writes_checkpoint_and_sidecar(tmp_path, scene_bag, capsys):
    import json

    import yaml

    from navscore_ros.cli import main

    config = tmp_path / "planners.yaml"
    tiny = {k: v for k, v in small_config("mf8").to_dict().items() if k not in ("profile",)}
    config.write_text(yaml.safe_dump({"profiles": {"mf8": {**tiny, "epochs": 1}}}))
    out = tmp_path / "mf8.pt"
    args = ["train-planner", "--profile", "mf8", "--scenes", str(scene_bag), "--out", str(out), "--config", str(config)]
    assert main(args) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["command"].startswith("navscore ") or meta["command"] == ""
    assert meta["num_scenes"] == 32 and meta["seed"] == 0 and len(meta["data_hash"]) == 64
    assert meta["config"]["num_proposals"] == 6 and meta["metric_version"]
    planner = load_planner(out, "mf8")
    assert planner.meta["data_hash"] == meta["data_hash"]
    last = last_json(capsys.readouterr().out)
    assert last["checkpoint"] == str(out)
    # the same command on the same scenes reproduces the data hash and the weights
    out2 = tmp_path / "again.pt"
    assert main(args[:-4] + ["--out", str(out2), "--config", str(config)]) == 0
    a, b = torch.load(out, weights_only=True), torch.load(out2, weights_only=True)
    assert a["meta"]["data_hash"] == b["meta"]["data_hash"]
    for key, value in a["state_dict"].items():
        torch.testing.assert_close(value, b["state_dict"][key])


def test_cli_propose_and_logged_replay(tmp_path, scene_bag, saved):
    from navscore_ros.cli import main
    from navscore_ros.core.data.bags import read_pools

    ckpt, planner = saved
    out = tmp_path / "with_pools"
    assert main(["planners", "propose", "--planner", "mf8", "--checkpoint", str(ckpt), "--scenes", str(scene_bag),
                 "--out", str(out), "--max-scenes", "5"]) == 0
    pools = list(read_pools(out))
    assert len(pools) == 5
    logged = LoggedPoolPlanner.from_bag(out)
    assert logged.name == "mf8" and len(logged) == 5
    scene = make_scene(2)
    np.testing.assert_allclose(logged.propose(scene).trajectories, planner.propose(scene).trajectories, atol=1e-5)
    assert main(["planners", "propose", "--planner", "dd20", "--checkpoint", str(ckpt), "--scenes", str(scene_bag),
                 "--out", str(tmp_path / "x")]) == 1  # wrong profile: a clear error, not a traceback


def test_cli_bench_planner_prints_json_last(tmp_path, scene_bag, scenes, capsys, monkeypatch):
    import json

    from threadpoolctl import threadpool_info

    from navscore_ros.cli import main
    from navscore_ros.core.planners import bench

    for profile in ("dd20", "mf8"):
        planner = untrained(profile, scenes)
        save_checkpoint(tmp_path / f"{profile}.pt", planner.model, planner.cfg, {})
    threads, blas = torch.get_num_threads(), [p["num_threads"] for p in threadpool_info()]
    seen = []  # the thread counts each engine was built and timed with (the real builder runs)
    build = bench.bench_planner
    monkeypatch.setattr(bench, "bench_planner", lambda *a, **k: seen.append(
        (torch.get_num_threads(), {p["num_threads"] for p in threadpool_info()})) or build(*a, **k))
    assert main(["bench", "planner", "--scenes", str(scene_bag), "--seconds", "0.05", "--batch-size", "8",
                 "--checkpoint-dir", str(tmp_path)]) == 0
    assert seen and all(s == (1, {1}) for s in seen), seen  # measured on one core: torch and BLAS
    assert torch.get_num_threads() == threads  # and the process is left as it was
    assert [p["num_threads"] for p in threadpool_info()] == blas
    lines = capsys.readouterr().out.strip().splitlines()
    last = json.loads(lines[-1])
    rates = {f"{p}_{k}": last[f"{p}_{k}"] for p in ("dd20", "mf8")
             for k in ("pools_per_s", "torch_pools_per_s", "batched_pools_per_s", "batched_torch_pools_per_s")}
    assert last["engine"] == "onnx" and last["threads"] == 1 and min(rates.values()) > 0
    for p in ("dd20", "mf8"):  # the runtime's figure and its torch baseline from the same run, and their ratio
        assert last[f"{p}_onnx_speedup"] == pytest.approx(last[f"{p}_pools_per_s"] / last[f"{p}_torch_pools_per_s"],
                                                          abs=0.01)
        assert any(line.startswith(f"{p}, one scene per call") and "onnx" in line and "torch" in line for line in lines)


# --- pool statistics (with the project's real labeler) ---------------------------------------------

def blocked_road_scene() -> Scene:
    """A straight road with a parked car 20 m ahead; the human brakes to a stop 10 m ahead."""
    speed = 5.0
    t = np.arange(1, 9) * 0.5
    x = np.minimum(speed * t - 0.5 * 1.25 * t**2, 10.0)  # brake at 1.25 m/s^2 -> stops at 10 m
    human = np.stack([x, np.zeros(8), np.zeros(8)], axis=1)
    road = MapPolygon("road", MapType.ROADBLOCK, rect(-30, 120, -2.0, 5.0), speed_limit=15.0)
    lane = MapPolygon("lane", MapType.LANE, rect(-30, 120, -1.7, 1.7))
    layers = straight_road(road, lane, route=["lane"], centerline_x=np.linspace(-30.0, 120.0, 76))
    return build_scene("blocked", speed=speed, map=layers, agents=[car(20.0, id="parked")], human=human,
                       log_name="log-blocked", split="test")


def test_pool_statistics_count_failures_and_the_pick_gap():
    from navscore_ros.core.planners.stats import pool_statistics

    scene = blocked_road_scene()
    t = np.arange(1, 9) * 0.5
    human = scene.human_trajectory
    crash = straight_trajectory(6.0)  # drives into the parked car
    off_road = np.stack([5.0 * t, np.linspace(1.0, 9.0, 8), np.full(8, 0.4)], axis=1)  # leaves the road to the left
    trajs = np.stack([human, crash, off_road, human + [0.3, 0.0, 0.0]])
    scores = np.array([0.1, 0.2, 0.6, 0.1])  # the planner prefers the off-road proposal
    pool = CandidatePool("blocked", "toy", trajs, scores, np.zeros((3, 8), np.float32))
    stats = pool_statistics([scene], LoggedPoolPlanner([pool]).propose_batch)
    assert stats["scenes"] == 1 and stats["proposals"] == 4
    assert stats["nc_fail_rate"] == pytest.approx(0.25)
    assert stats["dac_fail_rate"] == pytest.approx(0.25)
    assert stats["own_pick_epdms"] == 0.0
    assert stats["best_of_n_epdms"] > 0.5 and stats["gap"] == pytest.approx(stats["best_of_n_epdms"])
    assert stats["own_pick_is_best_rate"] == 0.0
    assert stats["near_human_fraction"] == pytest.approx(0.5)  # human and human + 0.3 m
    assert stats["human_epdms"] > 0.5


def test_pool_statistics_ec_rates_use_the_previous_own_pick():
    """Two consecutive frames of a log: frame 1's smooth proposal keeps frame 0's constant speed (EC = 1),
    its zigzag proposal does not (EC = 0) and is the planner's pick. A third scene from another log has
    no previous frame and does not count."""
    from dataclasses import replace as dc_replace

    from navscore_ros.core.planners.stats import pool_statistics

    base = make_scene(0, n_agents=0)  # the human drives straight at constant speed
    f0 = dc_replace(base, token="f0", log_name="log")
    f1 = dc_replace(base, token="f1", log_name="log", previous_token="f0")
    other = dc_replace(base, token="g0", log_name="other", previous_token="missing")
    human = base.human_trajectory
    zigzag = human + np.array([[0.6 * (-1) ** k, 0.0, 0.0] for k in range(8)])  # surges and brakes
    ctx = np.zeros((3, 8), np.float32)
    pools = [CandidatePool("f0", "toy", human[None], np.array([1.0]), ctx),
             CandidatePool("f1", "toy", np.stack([human, zigzag]), np.array([0.3, 0.7]), ctx),
             CandidatePool("g0", "toy", np.stack([zigzag, zigzag]), np.array([0.5, 0.5]), ctx)]
    stats = pool_statistics([f0, f1, other], LoggedPoolPlanner(pools).propose_batch, with_human=False)
    assert stats["ec_frames"] == 1
    assert stats["own_pick_ec_rate"] == 0.0 and stats["best_of_n_ec_rate"] == 1.0
    assert stats["proposal_ec_rate"] == pytest.approx(0.5)


def test_route_rollout_drives_the_centerline_at_the_current_speed():
    from navscore_ros.core.planners.features import to_local

    scenes = [make_scene(i) for i in range(6)]
    f = featurize(scenes)
    humans = np.stack([s.human_trajectory for s in scenes])  # the human drives the arc at constant speed
    local = to_local(f.route_rollout.astype(np.float64), humans)
    assert np.abs(local[..., :2]).max() < 0.05 and np.abs(local[..., 2]).max() < 0.01
    # an ego 1.5 m left of the centerline starts there (lateral 0 from the unshifted rollout) and merges
    # onto the centerline by 4 s
    shifted = make_scene(1)
    ego_left = MapLayers(shifted.map.polygons, shifted.map.route_lane_ids, shifted.map.centerline - [0.0, 1.5],
                         shifted.map.traffic_lights)
    roll = featurize([Scene("left", "l", shifted.ego, shifted.agents, ego_left, None)]).route_rollout[0]
    straight = featurize([shifted]).route_rollout[0]
    lat = to_local(straight.astype(np.float64)[None], roll.astype(np.float64)[None])[0, :, 1]
    np.testing.assert_allclose(lat, -1.5 * np.arange(1, 9) / 8, atol=0.05)  # ends on the shifted centerline


@pytest.mark.parametrize("profile, n, d", [("dd20", 20, 256), ("mf8", 8, 128)])
def test_shipped_checkpoints_load_and_say_how_they_were_made(profile, n, d, repo):
    import json

    path = repo / "checkpoints" / "planners" / f"{profile}.pt"
    assert path.stat().st_size <= 10 * 1024 * 1024
    planner = load_planner(None, profile)
    assert (planner.name, planner.num_proposals, planner.context_dim) == (profile, n, d)
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["command"].startswith(f"navscore train-planner --profile {profile}")
    assert len(meta["data_hash"]) == 64 and meta["metric_version"].startswith("epdms-")
    assert meta == planner.meta  # the sidecar is the checkpoint's own record
    assert not any(word.startswith("/") for word in meta["scenes"].split())  # no absolute paths of this machine
    # shipped pools draw smooth generation noise (per-pose noise made every proposal fail EC)
    assert planner.cfg.noise_basis == "smooth" and meta["config"]["noise_basis"] == "smooth"
    pool = planner.propose(make_scene(7))
    assert pool.trajectories.shape == (n, 8, 3) and pool.context.shape == (planner.cfg.features.num_tokens, d)


def test_cli_train_from_generated_procedural_logs_and_stats(tmp_path, capsys):
    import json

    import yaml

    from navscore_ros.cli import main

    config = tmp_path / "planners.yaml"
    tiny = {k: v for k, v in small_config("dd20").to_dict().items() if k != "profile"}
    config.write_text(yaml.safe_dump({"profiles": {"dd20": {**tiny, "epochs": 1}}}))
    out = tmp_path / "dd20.pt"
    assert main(["train-planner", "--profile", "dd20", "--procedural-logs", "1", "--procedural-seed", "3",
                 "--out", str(out), "--config", str(config)]) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["scenes"].startswith("procedural train split: 1 logs, seed 3") and meta["num_scenes"] > 10
    assert meta["scenes"].endswith("config config/scenes.yaml")  # repo-relative, not this machine's path
    from navscore_ros.core.data.bags import write_scenes

    write_scenes(tmp_path / "scenes", [make_scene(i) for i in range(3)])
    capsys.readouterr()
    assert main(["planners", "stats", "--planner", "dd20", "--checkpoint", str(out), "--scenes",
                 str(tmp_path / "scenes")]) == 0
    summary = last_json(capsys.readouterr().out)
    assert summary["planner"] == "dd20" and summary["scenes"] == 3 and summary["proposals"] == 18
    assert 0.0 <= summary["nc_fail_rate"] <= 1.0 and summary["best_of_n_epdms"] >= summary["own_pick_epdms"]


# --- reversing -----------------------------------------------------------------------------------


def test_backward_motion_measures_metres_driven_backwards():
    from navscore_ros.core.planners.losses import backward_motion

    t = np.arange(1, 9) * 0.5
    forward = np.stack([5.0 * t, np.zeros(8), np.zeros(8)], axis=1)
    standing = np.zeros((8, 3))
    reversing = np.stack([-1.0 * t, np.zeros(8), np.zeros(8)], axis=1)  # 4 m backwards
    facing_back = np.stack([-2.0 * t, np.zeros(8), np.full(8, np.pi)], axis=1)  # turned around: forward after step 1
    got = backward_motion(torch.tensor(np.stack([forward, standing, reversing, facing_back])[None], dtype=torch.float32))
    np.testing.assert_allclose(got.numpy()[0], [0.0, 0.0, 4.0, 1.0], atol=1e-5)


def test_reverse_penalty_stops_a_standstill_pool_from_backing_up():
    """The mechanism: half the training humans brake to a stop, so some route-frame anchors sit 15-33 m behind
    the constant-speed rollout; at a standstill the rollout is the origin, and those modes (far from the human,
    no imitation target) end behind the ego. The penalty gives every mode 'do not reverse'."""
    import dataclasses

    t = np.arange(1, 9) * 0.5

    def braking(seed: int) -> Scene:
        s = make_scene(seed)
        v = float(np.hypot(*s.ego.velocity))
        a = max(v / 3.0, 0.5)
        x = np.where(t < v / a, v * t - 0.5 * a * t ** 2, v * v / (2 * a))
        return dataclasses.replace(s, human_trajectory=np.stack([x, np.zeros(8), np.zeros(8)], axis=1))

    data = [braking(i) if i % 2 else make_scene(i) for i in range(300, 348)]
    standing = [s for s in (make_scene(100 + i) for i in range(60)) if np.hypot(*s.ego.velocity) < 1.5]
    assert len(standing) >= 5
    rates = {}
    for weight in (0.0, 1.0):
        cfg = small_config("dd20", epochs=16, lr=3e-3, batch_size=8, reverse_weight=weight)
        planner, stats = train_planner(data, cfg, log=lambda _msg: None)
        assert "reverse" in stats["epochs"][-1]
        assert planner.model.anchors[:, -1, 0].min() < -10.0  # braking anchors, behind the rollout
        pools = planner.propose_batch(standing)
        rates[weight] = float(np.mean([np.mean(p.trajectories[:, -1, 0] < -1.0) for p in pools]))
    assert rates[0.0] > 0.3 and rates[1.0] <= 0.03, rates


def test_shipped_planners_do_not_reverse_on_real_standstill_scenes(repo):
    """bags/nuscenes_mini: a quarter of the windows stand still (scene-0553, -0757, -1100); the shipped
    planners before the reverse penalty ended half of those proposals more than 1 m behind the ego."""
    import itertools

    from navscore_ros.core.data.bags import read_scenes
    from navscore_ros.core.planners.stats import pool_statistics

    slow = [s for s in itertools.islice(read_scenes(repo / "bags" / "nuscenes_mini"), 0, None, 2)
            if np.hypot(*s.ego.velocity) < 2.0]
    assert len(slow) >= 30
    for profile in ("dd20", "mf8"):
        planner = load_planner(None, profile)
        assert planner.cfg.reverse_weight > 0
        rates = [np.mean(p.trajectories[:, -1, 0] < -1.0) for p in planner.propose_batch(slow)]
        assert np.mean(rates) <= 0.03, (profile, np.mean(rates))
    stats = pool_statistics(slow[:6], load_planner(None, "mf8").propose_batch)
    assert stats["reversing_rate"] == pytest.approx(0.0, abs=0.03) and "reversing_scenes_rate" in stats
