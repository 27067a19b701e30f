"""Planner profiles: every size and hyperparameter of the two built-in planners, stored in checkpoints.

``PROFILES`` holds the defaults; ``config/planners.yaml`` mirrors them (``navscore train-planner`` reads
that file when given ``--config``), and a checkpoint stores the exact config it was trained with, so a
loaded planner never depends on the current defaults.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from navscore_ros.core.planners.features import FeatureSpec
from navscore_ros.foundation.config import check_keys


@dataclass(frozen=True)
class PlannerConfig:
    """One planner profile.

    profile: "dd20" (DiffusionDrive-like anchors + refinement decoder) or "mf8" (MeanFuser-like one-step
        generation from noise around mixture anchors).
    num_proposals: N, the pool size; d_model: D, the context-token width.
    noise_scale: generation noise. dd20: the std [m] of the noise added to each anchor at its last pose
        (growing linearly from 0 at t0; headings get noise_scale * heading_noise [rad]); mf8: a
        temperature multiplying each mixture component's own per-pose std.
    noise_basis: how the generation noise varies over the 8 poses. "smooth" (the default): per
        trajectory and channel (along, lateral, heading offsets in the anchor frame) ``noise_order``
        standard-normal coefficients on the smooth basis of :func:`.noise.smooth_basis` (powers of
        t / 4 s, each pose's row scaled to unit norm), so each pose still has unit variance but the
        noise is one smooth curve over time, as a generative planner's samples are; "pose": i.i.d.
        noise per pose (the first shipped checkpoints), which makes every proposal jerk from pose to
        pose and fail two-frame comfort (EC).
    noise_order: number of smooth basis functions (1 = a constant offset, 2 = + a linear trend, ...).
    denoise_steps: dd20 only, refinement passes of the decoder (DiffusionDrive uses 2 truncated steps).
    anchor_frame: what the anchors are offsets from, pose by pose in its local frame: "route" (driving
        the route centerline at the current speed, so a mode means "brake / keep / speed up / change
        lane / turn off" on any road; the default), "constant_velocity" (the straight rollout v0 * t) or
        "ego" (absolute ego-frame anchors, as DiffusionDrive's). Our small planners learn from ~3k
        scenes instead of navtrain's 100k, so the route frame gives them the lane-following prior a
        real planner learns from data.
    noise_seed: mixed with the scene token to seed a scene's generation noise (deterministic pools).
    Training: seed, epochs, batch_size, lr, weight_decay, cls_weight (confidence loss weight),
    soft_wta_weight / soft_wta_sigma [m]: the pull of non-winning modes towards the human trajectory
    (see :mod:`.losses`; 0 = plain winner-takes-all); reverse_weight: the penalty on every mode's
    backward motion (:func:`.losses.backward_motion`; modes far from the human get no other target,
    and without it half of a standstill pool backs up).
    """

    profile: str
    num_proposals: int
    d_model: int
    encoder_layers: int = 2
    heads: int = 4
    ffn: int = 512
    decoder_layers: int = 2
    noise_scale: float = 0.5
    heading_noise: float = 0.05
    noise_basis: str = "pose"  # the default of configs that predate the field (old checkpoints)
    noise_order: int = 3
    denoise_steps: int = 1
    anchor_frame: str = "route"
    noise_seed: int = 0
    features: FeatureSpec = field(default_factory=FeatureSpec)
    seed: int = 0
    epochs: int = 8
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    cls_weight: float = 0.5
    soft_wta_weight: float = 0.5
    soft_wta_sigma: float = 4.0
    reverse_weight: float = 0.0  # the default of configs that predate the field (no reversing penalty)

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(data: dict) -> PlannerConfig:
        """Inverse of :meth:`to_dict`; unknown keys are an error (a checkpoint from another version)."""
        data = dict(data)
        check_keys(data, PlannerConfig, "planner config")
        feats = data.pop("features", {})
        if isinstance(feats, dict):
            check_keys(feats, FeatureSpec, "planner config", prefix="features.")
            feats = FeatureSpec(**feats)
        return PlannerConfig(features=feats, **data)

    def with_overrides(self, overrides: dict) -> PlannerConfig:
        merged = self.to_dict()
        feats = {**merged.pop("features"), **overrides.get("features", {})}
        merged.update({k: v for k, v in overrides.items() if k != "features"})
        merged["features"] = feats
        return PlannerConfig.from_dict(merged)


PROFILES: dict[str, PlannerConfig] = {
    "dd20": PlannerConfig(profile="dd20", num_proposals=20, d_model=256, encoder_layers=2, heads=8, ffn=512,
                          decoder_layers=1, noise_scale=0.5, noise_basis="smooth", noise_order=3, denoise_steps=2,
                          epochs=8, reverse_weight=1.0),
    "mf8": PlannerConfig(profile="mf8", num_proposals=8, d_model=128, encoder_layers=2, heads=4, ffn=256,
                         decoder_layers=2, noise_scale=0.45, noise_basis="smooth", noise_order=3, epochs=8,
                         reverse_weight=1.0),
}


def profile_config(profile: str, overrides: dict | None = None) -> PlannerConfig:
    """The default config of ``profile`` with optional overrides (e.g. from config/planners.yaml)."""
    if profile not in PROFILES:
        raise ValueError(f"unknown planner profile {profile!r}; known: {sorted(PROFILES)}")
    cfg = PROFILES[profile]
    return cfg.with_overrides(overrides) if overrides else replace(cfg)
