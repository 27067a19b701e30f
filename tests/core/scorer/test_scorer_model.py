"""Tests of the scorer's model, loss, composition and checkpoints (navscore_ros.core.scorer).

The grouped Scorer is checked against a plain per-component reference (a Python loop over the nine
networks using slice j of every grouped parameter and hand-written attention), so "nine independent
networks" is asserted on the numbers, not just on the parameter shapes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from navscore_ros.core.metric.config import SUBSCORES
from navscore_ros.core.metric.score import epdms_score
from navscore_ros.core.scorer.bench import bench_scorer
from navscore_ros.core.scorer.compose import (
    COMPOSITIONS,
    compose,
    compose_epdms,
    compose_epdms_np,
    select,
    select_batch,
)
from navscore_ros.core.scorer.loss import scorer_loss
from navscore_ros.core.scorer.model import (
    CHECKPOINT_FORMAT,
    Scorer,
    ScorerCheckpointError,
    ScorerConfig,
    context_mask,
    load_scorer,
    save_scorer,
)

SMALL = ScorerConfig(context_dim=12, width=16, heads=4, ffn=24, layers=2)


def make_scorer(cfg: ScorerConfig = SMALL, seed: int = 0) -> Scorer:
    torch.manual_seed(seed)
    model = Scorer(cfg).eval()
    with torch.no_grad():  # non-trivial LN affine and normalisation, so the reference checks their use
        for name, p in model.named_parameters():
            if "norm" in name:
                p.add_(0.1 * torch.randn_like(p))
    model.set_normalisation(np.linspace(-1, 1, 24), np.linspace(0.5, 2.0, 24))
    return model


def make_inputs(cfg: ScorerConfig = SMALL, b: int = 3, n: int = 5, t: int = 7, seed: int = 1):
    """Random inputs with padding: scene 1 has 2 padded candidates and 3 padded tokens (zeroed, as the
    planners emit them), scene 2 has every token padded."""
    g = torch.Generator().manual_seed(seed)
    traj = torch.randn(b, n, 8, 3, generator=g) * 3
    context = torch.randn(b, t, cfg.context_dim, generator=g)
    cand_mask = torch.ones(b, n, dtype=torch.bool)
    cand_mask[1, -2:] = False
    ctx_mask = torch.ones(b, t, dtype=torch.bool)
    ctx_mask[1, -3:] = False
    if b > 2:
        ctx_mask[2] = False
    context = context * ctx_mask[..., None]
    return traj, cand_mask, context, ctx_mask


# ----------------------------------------------------------------------------------------------------------
# a plain per-component reference forward


def ref_linear(module, j, x):
    return x @ module.weight[j] + module.bias[j]


def ref_ln(module, j, x):
    mu = x.mean(-1, keepdim=True)
    var = x.var(-1, unbiased=False, keepdim=True)
    return (x - mu) / torch.sqrt(var + 1e-5) * module.weight[j] + module.bias[j]


def ref_mlp(module, j, x):
    return ref_linear(module.fc2, j, F.gelu(ref_linear(module.fc1, j, x)))


def ref_attention(q, k, v, key_mask, heads):
    """q (Nq, W), k/v (Nk, W), key_mask (Nk,) True = attend; hand-written softmax attention."""
    hd = q.shape[-1] // heads
    out = []
    for h in range(heads):
        sl = slice(h * hd, (h + 1) * hd)
        s = q[:, sl] @ k[:, sl].T / math.sqrt(hd)
        s = s.masked_fill(~key_mask[None, :], float("-inf"))
        out.append(torch.softmax(s, dim=-1) @ v[:, sl])
    return torch.cat(out, dim=-1)


def reference_forward(model: Scorer, traj, cand_mask, context, ctx_mask) -> torch.Tensor:
    cfg = model.cfg
    w = cfg.width
    b, n = cand_mask.shape
    out = torch.zeros(b, n, len(SUBSCORES))
    for s in range(b):
        real = cand_mask[s]
        tok = ctx_mask[s].clone()
        if not tok.any():
            tok[0] = True  # documented: an all-padded context keeps token 0 (zeroed)
        x_in = (traj[s][real].reshape(-1, 24) - model.traj_mean) / model.traj_std
        ctx = torch.where(tok[:, None], context[s], 0.0)[tok]
        for j in range(len(SUBSCORES)):
            x = ref_mlp(model.embed, j, x_in)
            mem = ref_linear(model.context_proj, j, ctx)
            for layer in model.layers:
                qkv = ref_linear(layer.self_qkv, j, ref_ln(layer.norm1, j, x))
                q, k, v = qkv[:, :w], qkv[:, w:2 * w], qkv[:, 2 * w:]
                x = x + ref_linear(layer.self_out, j, ref_attention(q, k, v, torch.ones(len(x), dtype=torch.bool),
                                                                     cfg.heads))
                q = ref_linear(layer.cross_q, j, ref_ln(layer.norm2, j, x))
                kv = ref_linear(layer.cross_kv, j, mem)
                att = ref_attention(q, kv[:, :w], kv[:, w:], torch.ones(len(mem), dtype=torch.bool), cfg.heads)
                x = x + ref_linear(layer.cross_out, j, att)
                x = x + ref_mlp(layer.ffn, j, ref_ln(layer.norm3, j, x))
            out[s, real, j] = ref_mlp(model.head, j, ref_ln(model.norm, j, x))[:, 0]
    return out


def test_grouped_equals_nine_separate_networks():
    model = make_scorer()
    inputs = make_inputs()
    with torch.no_grad():
        got = model(*inputs)
        want = reference_forward(model, *inputs)
    assert got.shape == (3, 5, 9)
    assert torch.isfinite(got).all()
    real = inputs[1]
    torch.testing.assert_close(got[real], want[real], atol=1e-5, rtol=1e-5)
    probs = model.probabilities(*inputs)
    torch.testing.assert_close(probs, torch.sigmoid(got))


def test_every_parameter_is_grouped_and_networks_share_no_weights():
    model = make_scorer()
    params = dict(model.named_parameters())
    assert all(p.shape[0] == len(SUBSCORES) for p in params.values())
    inputs = make_inputs()
    for j in (0, 4, 8):
        model.zero_grad()
        model(*inputs)[..., j][inputs[1]].sum().backward()
        for name, p in params.items():
            others = torch.cat([p.grad[i].flatten() for i in range(len(SUBSCORES)) if i != j])
            assert torch.count_nonzero(others) == 0, f"{name}: component {j}'s output reaches other slices"
            assert torch.count_nonzero(p.grad[j]) > 0, f"{name}: slice {j} gets no gradient"


def test_padding_invariance_and_permutation_equivariance():
    model = make_scorer()
    traj, cand_mask, context, ctx_mask = make_inputs()
    with torch.no_grad():
        base = model(traj, cand_mask, context, ctx_mask)
        # three extra padded candidates (garbage content, even NaN) and four extra padded tokens
        traj2 = torch.cat([traj, torch.full((3, 3, 8, 3), float("nan"))], dim=1)
        cand2 = torch.cat([cand_mask, torch.zeros(3, 3, dtype=torch.bool)], dim=1)
        ctx2 = torch.cat([context, torch.randn(3, 4, SMALL.context_dim)], dim=1)
        cmask2 = torch.cat([ctx_mask, torch.zeros(3, 4, dtype=torch.bool)], dim=1)
        padded = model(traj2, cand2, ctx2, cmask2)
        assert torch.isfinite(padded).all()
        torch.testing.assert_close(padded[:, :5][cand_mask], base[cand_mask], atol=1e-5, rtol=0)
        # padded token content does not matter either
        ctx3 = context.clone()
        ctx3[~ctx_mask] = 7.0
        torch.testing.assert_close(model(traj, cand_mask, ctx3, ctx_mask)[cand_mask], base[cand_mask], atol=1e-6,
                                   rtol=0)
        # permuting the candidates of a scene permutes its outputs
        perm = torch.tensor([3, 0, 4, 1, 2])
        permuted = model(traj[:, perm], cand_mask[:, perm], context, ctx_mask)
        torch.testing.assert_close(permuted[0], base[0, perm], atol=1e-5, rtol=0)
        torch.testing.assert_close(permuted[2], base[2, perm], atol=1e-5, rtol=0)
        # every scene is scored independently of the batch
        alone = model(traj[:1], cand_mask[:1], context[:1], ctx_mask[:1])
        torch.testing.assert_close(alone[0], base[0], atol=1e-5, rtol=0)


def test_all_padded_context_and_all_padded_pool_stay_finite():
    model = make_scorer()
    traj, cand_mask, context, ctx_mask = make_inputs()
    cand_mask[0] = False
    with torch.no_grad():
        out = model(traj, cand_mask, context, torch.zeros_like(ctx_mask))
    assert torch.isfinite(out).all()


def test_context_mask_and_deterministic_init():
    ctx = torch.randn(2, 4, 3)
    ctx[0, 2:] = 0
    assert context_mask(ctx).tolist() == [[True, True, False, False], [True, True, True, True]]
    a, b = make_scorer(seed=3), make_scorer(seed=3)
    assert all(torch.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values(), strict=True))


def test_config_round_trip_and_validation():
    cfg = ScorerConfig(context_dim=128, width=32, heads=2, ffn=64, layers=1, dropout=0.1)
    assert ScorerConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="bogus"):
        ScorerConfig.from_dict({**cfg.to_dict(), "bogus": 1})
    with pytest.raises(ValueError, match="divisible"):
        ScorerConfig(context_dim=8, width=10, heads=4)


# ----------------------------------------------------------------------------------------------------------
# loss


def sigmoid(z):
    return 1.0 / (1.0 + np.exp(-z))


def numpy_loss(z: np.ndarray, y: np.ndarray, mask: np.ndarray, gamma: float = 2.0) -> tuple[float, list[float]]:
    """Paper eqs. (focal)/(loss) written out in numpy, lambda_j = 1."""
    yhat = sigmoid(z)
    comps = []
    for j, name in enumerate(SUBSCORES):
        used = mask & np.isfinite(y[..., j])
        if not used.any():
            comps.append(0.0)
            continue
        yh, yy = yhat[..., j][used], y[..., j][used]
        if name == "EP":
            comps.append(float(np.mean((yh - yy) ** 2)))
        else:
            p = yh * yy + (1 - yh) * (1 - yy)
            comps.append(float(np.mean(-((1 - p) ** gamma) * np.log(p))))
    return sum(comps), comps


def test_loss_matches_the_papers_equations():
    rng = np.random.default_rng(0)
    z = rng.normal(0, 2, (2, 4, 9))
    y = (rng.random((2, 4, 9)) < 0.7).astype(float)
    y[..., 4] = rng.random((2, 4))  # EP continuous
    y[0, 1, 0] = 0.5  # soft NC label
    y[1, 2, 2] = 0.5  # soft DDC label
    y[0, 0, 3] = np.nan  # undefined TLC
    y[:, :, 8] = np.nan  # EC undefined everywhere
    y[1, 3, :] = 1e3  # a padded row with garbage labels
    mask = np.ones((2, 4), bool)
    mask[1, 3] = False
    logits = torch.tensor(z, dtype=torch.float64, requires_grad=True)
    total, comps = scorer_loss(logits, torch.tensor(y), torch.tensor(mask))
    want_total, want = numpy_loss(z, y, mask)
    assert torch.isfinite(total)
    assert total.item() == pytest.approx(want_total, rel=1e-9)
    assert [float(comps[n]) for n in SUBSCORES] == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert float(comps["EC"]) == 0.0
    total.backward()
    g = logits.grad.numpy()
    assert abs(g[0, 1, 0]) < 1e-12 and abs(g[1, 2, 2]) < 1e-12  # y = 0.5: constant, no gradient
    assert np.all(g[1, 3] == 0) and g[0, 0, 3] == 0 and np.all(g[..., 8] == 0)  # unused labels: no gradient
    assert np.count_nonzero(g[0, 0, [0, 1, 2, 4]]) == 4
    # the y = 0.5 row adds the constant 0.25 * log 2 whatever the logit
    z2 = z.copy()
    z2[0, 1, 0] += 5.0
    assert float(scorer_loss(torch.tensor(z2), torch.tensor(y), torch.tensor(mask))[0]) == pytest.approx(want_total)


def test_loss_stable_for_extreme_logits_and_weights():
    z = torch.tensor([[[60.0, -60.0, 60.0, -60.0, 30.0, 0.0, 0.0, 0.0, 0.0]]], requires_grad=True)
    y = torch.tensor([[[0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 0.0]]])
    total, comps = scorer_loss(z, y, torch.ones(1, 1, dtype=torch.bool))
    total.backward()
    assert torch.isfinite(total) and torch.isfinite(z.grad).all()
    assert float(comps["NC"]) == pytest.approx(60.0, rel=1e-3)  # -(1 - p)^2 log p with log p = -60
    assert float(comps["DDC"]) < 1e-20
    weighted, _ = scorer_loss(z, y, torch.ones(1, 1, dtype=torch.bool), weights={"NC": 0.0, "DAC": 2.0})
    assert weighted.item() == pytest.approx(total.item() - float(comps["NC"]) + float(comps["DAC"]), rel=1e-6)
    with pytest.raises(ValueError, match="XX"):
        scorer_loss(z, y, torch.ones(1, 1, dtype=torch.bool), weights={"XX": 1.0})
    nan_total, nan_comps = scorer_loss(z, torch.full_like(y, float("nan")), torch.ones(1, 1, dtype=torch.bool))
    z.grad = None
    nan_total.backward()
    assert nan_total.item() == 0.0 and all(float(v) == 0.0 for v in nan_comps.values())
    assert torch.equal(z.grad, torch.zeros_like(z))  # undefined labels give no gradient (and no NaN)


# ----------------------------------------------------------------------------------------------------------
# composition and selection


def test_compose_equals_the_metric():
    rng = np.random.default_rng(1)
    pred = rng.random((6, 20, 9))
    pred[0, :3, :4] = 0.0
    for with_ec, name in ((True, "epdms"), (False, "epdms_no_ec")):
        cols = {n: pred[..., j] for j, n in enumerate(SUBSCORES)}
        if not with_ec:
            cols["EC"] = np.full(pred.shape[:-1], np.nan)
        want = epdms_score(cols)
        got = compose_epdms(torch.tensor(pred), with_ec=with_ec).numpy()
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(compose_epdms_np(pred, with_ec=with_ec), want, rtol=0, atol=0)
        np.testing.assert_allclose(compose(torch.tensor(pred), name).numpy(), want, rtol=1e-12, atol=1e-15)
    assert COMPOSITIONS == ("epdms", "epdms_no_ec")
    ones = torch.ones(9)
    assert float(compose_epdms(ones)) == pytest.approx(1.0) and float(compose_epdms(ones, with_ec=False)) == 1.0


def test_select_tie_break_and_masking():
    composed = np.array([0.2, 0.9, 0.5, 0.9, 0.95])
    assert select(composed) == 4
    assert select(composed, valid=np.array([1, 1, 1, 1, 0], bool)) == 1  # tie 0.9: the lowest index
    assert select(np.array([np.nan, 0.1, 0.1], np.float32)) == 1
    assert select(np.array([1.0, -np.inf, -np.inf]), valid=np.array([False, True, True])) == 1
    batch = np.array([[0.3, 0.3, 0.3], [0.1, 0.7, 0.7], [0.9, 0.2, 0.2]])
    valid = np.array([[False, True, True], [True, True, True], [False, True, True]])
    assert select_batch(batch, valid).tolist() == [1, 1, 1]
    with pytest.raises(ValueError, match="no valid"):
        select_batch(batch, np.zeros_like(valid))


# ----------------------------------------------------------------------------------------------------------
# checkpoints, size, bench


def test_checkpoint_round_trip(tmp_path):
    model = make_scorer()
    inputs = make_inputs()
    path = tmp_path / "scorer.pt"
    save_scorer(path, model, SMALL, {"epoch": 3, "path": tmp_path})
    loaded, cfg, meta = load_scorer(path)
    assert cfg == SMALL and meta == {"epoch": 3, "path": str(tmp_path)} and not loaded.training
    assert all(p.dtype == torch.float32 for p in loaded.state_dict().values())
    torch.testing.assert_close(loaded.traj_std, model.traj_std, rtol=0, atol=0)  # buffers stay float32
    for name, p in loaded.named_parameters():  # parameters are exactly the float16 rounding of the originals
        assert torch.equal(p, dict(model.named_parameters())[name].half().float())
    with torch.no_grad():
        a, b = model(*inputs), loaded(*inputs)
    err = float((a - b)[inputs[1]].abs().max())
    assert 0 < err < 1e-2


def test_checkpoint_errors_name_the_file(tmp_path):
    model = make_scorer()
    missing = tmp_path / "none.pt"
    with pytest.raises(ScorerCheckpointError, match="none.pt.*not found"):
        load_scorer(missing)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a torch file")
    with pytest.raises(ScorerCheckpointError, match="corrupt.pt.*corrupt"):
        load_scorer(corrupt)
    other = tmp_path / "other.pt"
    torch.save({"format": "navscore-planner-v1", "state_dict": {}}, other)
    with pytest.raises(ScorerCheckpointError, match=f"other.pt.*{CHECKPOINT_FORMAT}"):
        load_scorer(other)
    wrong = tmp_path / "wrong.pt"
    save_scorer(wrong, model, ScorerConfig(context_dim=12, width=32, heads=4, ffn=24, layers=2), {})
    with pytest.raises(ScorerCheckpointError, match="wrong.pt.*does not fit"):
        load_scorer(wrong)
    unknown = tmp_path / "unknown.pt"
    save_scorer(unknown, model, SMALL, {})
    payload = torch.load(unknown, weights_only=True)
    payload["config"]["extra"] = 1
    torch.save(payload, unknown)
    with pytest.raises(ScorerCheckpointError, match="unknown.pt.*extra"):
        load_scorer(unknown)


def test_default_cpu_checkpoint_under_10_mb(tmp_path):
    cfg = ScorerConfig(context_dim=256)
    torch.manual_seed(0)
    model = Scorer(cfg)
    path = tmp_path / "default.pt"
    save_scorer(path, model, cfg, {})
    size = path.stat().st_size
    assert size < 10 * 2**20
    assert size > 2 * model.num_parameters()  # float16 parameters really are in the file


def test_bench_smoke():
    out = bench_scorer(SMALL, pool=6, tokens=5, seconds=0.2, train_batch_scenes=2, train_rows_per_scene=4,
                       train_threads=1)
    for key in ("p50_ms", "p99_ms", "train_rows_per_s"):
        assert math.isfinite(out[key]) and out[key] > 0
    assert out["p99_ms"] >= out["p50_ms"] and out["parameters"] == Scorer(SMALL).num_parameters()
