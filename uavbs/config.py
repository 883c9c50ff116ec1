"""Every configurable fact of uavbs, with its default, in one place.

The sections mirror `docs/spec.md`: `EnvConfig` (§1-§3), `TRPOConfig` (§5), `RolloutConfig`,
`EvalConfig`, `CheckpointConfig` (§6) and `ExperimentConfig`, which is one YAML file of
`configs/`. Every model forbids unknown keys and is frozen, so a config that validated
once cannot drift. `ConfigError` turns pydantic's report into one message that names
the source (file or argument) and the dotted field path, with a did-you-mean for typos.
"""

from __future__ import annotations

import difflib
import itertools
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

RADIO_NAMES = ("high-rise", "dense-urban", "urban", "suburban")


class ConfigError(ValueError):
    """A configuration problem, already phrased for the user (source + field path)."""


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


class EnvConfig(_Frozen):
    """The UAV-BS scenario, radio model and decision problem (spec §1-§3)."""

    # --- scenario (spec §1) ---
    area_half_width: float = Field(2000.0, gt=0, description="search square is [-L, L]^2 (m)")
    h_min: float = Field(40.0, ge=0, description="lowest allowed altitude H_min (m)")
    h_max: float = Field(150.0, gt=0, description="highest allowed altitude H_max (m)")
    v_min: float = Field(0.0, ge=0, description="lowest UAV speed v_min (m/s)")
    v_max: float = Field(100.0, gt=0, description="highest UAV speed v_max (m/s)")
    dt: float = Field(1.0, gt=0, description="slot length Δt (s)")
    max_steps: int = Field(500, ge=1, description="episode length T (slots); a truncation")
    cluster_center: tuple[float, float] | list[tuple[float, float]] | Literal["random"] = Field(
        (1500.0, 1500.0),
        description="cluster centre (m): a fixed [x, y]; 'random', a new centre every episode, uniform "
        "over the square less a margin of cluster_radius; or a list of [x, y], one drawn uniformly "
        "every episode (both from the env's own streams)",
    )
    cluster_radius: float = Field(100.0, gt=0, description="cluster disk radius (m)")
    num_users: int = Field(10, ge=1, description="users K, uniform in the disk at reset")
    user_speed: float = Field(1.5, ge=0, description="user speed ~ U[0, u_max] (m/s)")
    start: Literal["random"] | tuple[float, float, float] = Field(
        "random", description="UAV start: 'random' (uniform) or a fixed [x, y, h]"
    )
    # --- radio model (spec §2) ---
    radio: Literal["high-rise", "dense-urban", "urban", "suburban"] = Field(
        "high-rise", description="row of the Al-Hourani table (paper env=0 is high-rise)"
    )
    beamwidth: float = Field(
        math.pi / 3, gt=0, lt=math.pi, description="antenna beam-width w (rad)"
    )
    main_lobe_const: float = Field(2.6, gt=0, description="G = const / w^2")
    side_lobe_ratio: float = Field(100.0, ge=1, description="g = G / ratio")
    carrier_frequency: float = Field(2e9, gt=0, description="f_c for free-space loss (Hz)")
    noise_dbm: float = Field(-170.0, description="noise power σ² (dBm)")
    uav_power: float = Field(1.0, gt=0, description="UAV transmit power P (W)")
    user_power: float = Field(1.0, gt=0, description="each user's uplink power (W)")
    nakagami_m: float = Field(10.0, ge=0.5, description="Nakagami-m shape under LoS")
    # --- decision problem (spec §3) ---
    reward: Literal["r1", "r2"] = Field("r1", description="r1 (scaled when violating) or r2")
    rss_term: Literal["db", "linear"] = Field(
        "db", description="reward's RSS term: snr in dB (default) or the paper's literal linear"
    )
    penalty_coef: float = Field(5.0, ge=0, description="weight of Δ_a in the reward")
    r1_violation_scale: float = Field(0.1, ge=0, description="r1 scales S by this when Δ_a > 0")
    snr_weight: float = Field(0.01, ge=0, description="weight of the SNR term in S")
    history: int = Field(
        1, ge=1, description="RSS vectors stacked; n > 1 also adds the last action"
    )
    observe_position: bool = Field(False, description="append the UAV's normalised (x, y, h)")
    observe_odometry: bool = Field(
        False,
        description="append what the UAV measures of itself: its displacement since the start "
        "(x, y, over area_half_width), its normalised altitude, and the geofence contact of its "
        "last move (+1 / −1 / 0 per axis); never its position",
    )
    observe_belief: bool = Field(
        False,
        description="append an RSS Bayes filter's estimate of the cluster centre relative to the UAV "
        "and its spread (uavbs/sim/belief.py: the radio model's RSS profile and the UAV's own "
        "displacement, never its position)",
    )
    belief_mode: bool = Field(
        False,
        description="append the belief filter's most likely cell relative to the UAV (x, y), divided "
        "by the area's half width, after its mean and spread; early on the posterior is a ring round "
        "the start whose mean is the start itself, and the mode picks a side (needs observe_belief)",
    )
    belief_heading: bool = Field(
        False,
        description="append the heading to the belief filter's most likely cell, its offset d from "
        "the UAV as d / max(|d|, v_max·dt): a unit vector beyond one slot's reach, shrinking to 0 at "
        "the mode, so that v_max times it is the filter policy's velocity (needs observe_belief)",
    )
    belief_heading_scale: Literal["velocity", "action"] = Field(
        "velocity",
        description="how belief_heading is scaled: velocity, the heading u itself; action, the raw "
        "action whose squash commands u (atanh(min(|u|, tanh 3))·u/|u| under squash radial, "
        "atanh(clip(u, ±tanh 3)) under tanh, u under none or clip), so that a policy copying it with gain 1 "
        "flies the filter policy to 99.5% of v_max and hovers on the mode (needs belief_heading)",
    )
    belief_cell: float = Field(
        100.0,
        gt=0,
        description="the belief filter's grid cell (m); the grid spans ±2·area_half_width",
    )
    belief_profile: Literal["model", "calibrated"] = Field(
        "model",
        description="the belief filter's RSS profile μ(r, h), s(r, h): model, derived from the radio "
        "model (spec §2); calibrated, measured by a campaign of random flights with a known position "
        "before training (uavbs/sim/calibration.py)",
    )
    belief_calibration_steps: int = Field(
        2_000_000,
        ge=10_000,
        description="env-steps (slots) the calibration campaign flies (belief_profile: calibrated)",
    )
    critic_center: bool = Field(
        False,
        description="append the episode's cluster centre, normalised, for the value net only (a "
        "privileged critic for a cluster anywhere: cluster_center random or a list); after "
        "critic_position's",
    )
    critic_position: bool = Field(
        False,
        description="append the UAV's normalised (x, y, h) for the value net only (a privileged critic in "
        "training); the policy still sees only the RSS part",
    )
    # --- action parameterisations (beyond the paper; spec §3) ---
    action_map: Literal["affine", "cartesian", "altitude"] = Field(
        "affine",
        description="affine: the paper's (speed, azimuth, polar) map; cartesian: velocity v_max·a in the "
        "unit ball, 0 = hover, |a| > 1 penalised by |a| − 1; altitude: horizontal velocity v_max·(a_x, a_y) "
        "in the unit disk and a_z the target altitude, affine onto [h_min, h_max] (reached within the speed "
        "limit), so the altitude band is never left",
    )
    shaping_weight: float = Field(
        0.0,
        ge=0,
        description="potential-based shaping of the learned reward, Φ = −w·distance/(v_max·Δt): γΦ(s′) − Φ(s) "
        "is added (info['reward'] stays r1/r2; the policy still sees only RSS); 0 = off",
    )
    shaping_gamma: float = Field(
        0.99,
        gt=0,
        le=1,
        description="γ of the shaping term; must be trpo.gamma to keep the optimal policy",
    )
    squash: Literal["none", "tanh", "radial", "clip"] = Field(
        "none",
        description="tanh: the env executes tanh(u) of the raw action u, per component (never outside "
        "the affine map's box); radial: the velocity part (altitude: (u_x, u_y); cartesian: all of u) "
        "scaled by tanh(|u|)/|u| into the unit disk or ball, the rest by tanh; clip: the velocity "
        "part projected into the disk or ball (speed linear in |u| up to v_max at |u| = 1), the rest "
        "clipped into [-1, 1]; so that no raw action is ever penalised; the policy's ratio and KL stay "
        "those of u, so TRPO is unchanged",
    )

    action_offset: Literal["none", "belief-mode"] = Field(
        "none",
        description="belief-mode: the policy's action is a residual on the Bayes filter policy's "
        "(full speed towards the belief's most likely cell, climbing to h_max): the env flies the "
        "sum of the two after `squash`, its velocity projected into the map's disk or ball and the "
        "rest clipped into [-1, 1], so a zero action flies the filter policy (needs observe_belief, "
        "the altitude or cartesian map and a squash)",
    )

    @model_validator(mode="after")
    def _consistent(self) -> EnvConfig:
        if self.h_min >= self.h_max:
            raise ValueError(f"h_min ({self.h_min}) must be below h_max ({self.h_max})")
        if self.v_min >= self.v_max:
            raise ValueError(f"v_min ({self.v_min}) must be below v_max ({self.v_max})")
        if self.squash in ("radial", "clip") and self.action_map == "affine":
            raise ValueError(
                f"squash {self.squash} is for the altitude and cartesian maps (their disk or ball); "
                "the affine map's box takes squash tanh"
            )
        L = self.area_half_width
        if self.cluster_radius >= L:
            raise ValueError(f"cluster_radius {self.cluster_radius} does not fit in [-{L}, {L}]^2")
        if isinstance(self.cluster_center, list) and not self.cluster_center:
            raise ValueError("cluster_center: an empty list (give at least one [x, y])")
        for cx, cy in self.cluster_centers():
            if max(abs(cx), abs(cy)) + self.cluster_radius > L:
                raise ValueError(
                    f"cluster_center {[cx, cy]} with cluster_radius {self.cluster_radius} "
                    f"lies outside the search area [-{L}, {L}]^2"
                )
        if self.start != "random":
            x, y, h = self.start
            if max(abs(x), abs(y)) > L or not self.h_min <= h <= self.h_max:
                raise ValueError(
                    f"start {self.start} lies outside the search area or altitude band"
                )
        return self

    @model_validator(mode="after")
    def _observation_consistent(self) -> EnvConfig:
        if self.belief_mode and not self.observe_belief:
            raise ValueError("belief_mode: the belief's mode needs observe_belief: true")
        if self.belief_heading and not self.observe_belief:
            raise ValueError("belief_heading: the heading to the mode needs observe_belief: true")
        if self.belief_heading_scale != "velocity" and not self.belief_heading:
            raise ValueError(
                f"belief_heading_scale: {self.belief_heading_scale} scales the heading to the mode, "
                "which needs belief_heading: true"
            )
        if self.action_offset != "none":
            if not self.observe_belief:
                raise ValueError(
                    f"action_offset: {self.action_offset} reads the belief filter (observe_belief: true)"
                )
            if self.action_map == "affine" or self.squash == "none":
                raise ValueError(
                    f"action_offset: {self.action_offset} adds a bounded residual in the altitude or "
                    "cartesian map's disk or ball (action_map altitude or cartesian, squash tanh, "
                    f"radial or clip), not action_map {self.action_map} with squash {self.squash}"
                )
        if self.critic_position and self.observe_position:
            raise ValueError(
                "critic_position: the policy already sees the position (observe_position)"
            )
        return self

    def cluster_centers(self) -> list[tuple[float, float]]:
        """The fixed centres an episode's cluster is drawn from: one, or the list (none if random)."""
        if self.cluster_center == "random":
            return []
        if isinstance(self.cluster_center, list):
            return [tuple(c) for c in self.cluster_center]
        return [self.cluster_center]

    @property
    def fixed_center(self) -> tuple[float, float] | None:
        """The cluster centre if every episode has the same one, else None."""
        centers = self.cluster_centers()
        return centers[0] if len(centers) == 1 else None


# EnvConfig fields that change what a policy sees or how it acts, not the world it flies in
OBSERVER_FIELDS = (
    "history",
    "observe_position",
    "observe_odometry",
    "critic_position",
    "critic_center",
    "observe_belief",
    "belief_mode",
    "belief_heading",
    "belief_heading_scale",
    "belief_profile",
    "belief_calibration_steps",
    "action_map",
    "squash",
    "action_offset",
    "shaping_weight",
    "shaping_gamma",
    "belief_cell",
)
# World fields that do not change the RSS a UAV hovering at a point measures: a belief filter's
# profile (and its calibration campaign) is the same whatever their values
PROFILE_FREE_FIELDS = (
    "cluster_center",  # a profile is RSS against the distance to the cluster, wherever it is
    "start",
    "max_steps",
    "v_min",
    "v_max",
    "reward",
    "rss_term",
    "penalty_coef",
    "r1_violation_scale",
    "snr_weight",
)


def profile_world(env: EnvConfig) -> EnvConfig:
    """What a belief filter's RSS profile depends on: `world_of(env)` with every
    `PROFILE_FREE_FIELDS` field at its default too."""
    fields = EnvConfig.model_fields
    return world_of(env).model_copy(update={f: fields[f].default for f in PROFILE_FREE_FIELDS})


def world_of(env: EnvConfig) -> EnvConfig:
    """The world an env flies in: `env` with every `OBSERVER_FIELDS` field at its default."""
    return env.model_copy(update={f: EnvConfig.model_fields[f].default for f in OBSERVER_FIELDS})


class TRPOConfig(_Frozen):
    """TRPO and its networks (spec §5)."""

    iterations: int = Field(4000, ge=1, description="outer iterations L")
    batch_size: int = Field(10000, ge=2, description="transitions N per iteration")
    max_kl: float = Field(0.02, gt=0, description="trust region δ (mean KL)")
    gamma: float = Field(0.99, ge=0, le=1, description="discount γ")
    gae_lambda: float = Field(0.94, ge=0, le=1, description="GAE λ")
    bootstrap_truncation: bool = Field(
        True, description="bootstrap V(s') at a time limit; false = the paper's treat-as-terminal"
    )
    normalize_advantages: bool = Field(True, description="standardise advantages per batch")
    cg_iters: int = Field(10, ge=1, description="conjugate-gradient iterations")
    cg_damping: float = Field(
        0.1,
        ge=0,
        description="damping λ: CG solves (F + λI)x = g, and the step length uses xᵀ(F + λI)x",
    )
    cg_residual_tol: float = Field(1e-10, ge=0, description="CG stops when r·r falls below this")
    backtrack_coef: float = Field(0.8, gt=0, lt=1, description="line-search factor α")
    backtrack_iters: int = Field(10, ge=1, description="line-search steps at most")
    fvp: Literal["analytic", "double_backprop"] = Field(
        "analytic", description="Fisher-vector product: analytic JᵀMJv or double backprop"
    )
    fvp_fraction: float = Field(1.0, gt=0, le=1, description="fraction of the batch used for FVP")
    fvp_min_states: int = Field(
        1000,
        ge=1,
        description="the FVP subsample never has fewer states (a few hundred made Pendulum unstable)",
    )
    fvp_matmul: Literal["float32", "bfloat16", "auto"] = Field(
        "float32",
        description="analytic FVP: hidden-to-hidden matmuls in bfloat16 (mixed precision) or float32; "
        "auto: bfloat16 where the CPU has AMX or AVX-512 BF16, else float32 (emulated bfloat16 is "
        "slower than float32)",
    )
    policy: Literal["mlp", "gru", "lstm", "histogram"] = Field(
        "mlp",
        description="mlp: π(a|s) of the current observation; gru / lstm: a GRU or an LSTM reads the "
        "observations of the episode and the trunk reads its state h_t (a memory of its own); "
        "histogram: a learned histogram filter over the cluster's offset from the start, whose "
        "per-slot likelihood of the RSS is an MLP (needs env.observe_odometry). All three need "
        "fvp: double_backprop",
    )
    recurrent_size: int = Field(
        64, ge=1, description="the GRU's or LSTM's h_t size (an LSTM also carries its cell c_t)"
    )
    histogram_cells: int = Field(
        16,
        ge=2,
        description="policy histogram: cells per side of the grid over offsets in [−2L, 2L]² "
        "(16: 500 m cells for the default L = 2000 m; the cost of an update grows with their number)",
    )
    histogram_basis: int = Field(
        30,
        ge=2,
        description="policy histogram: knots of the learned likelihood over the UAV's distance to "
        "a cell, evenly over [0, 2.9 L] (30: every 200 m for the default L = 2000 m), linear between them",
    )
    histogram_mode: bool = Field(
        False,
        description="policy histogram: the trunk also reads the posterior's most likely cell "
        "relative to the UAV and the heading to it (a unit vector until within half a cell), as "
        "env.belief_mode and belief_heading give the Bayes filter's; a posterior still a ring "
        "round the start has its mean on the start, and its mode picks a side",
    )
    bptt_length: int = Field(
        50,
        ge=0,
        description="a recurrent policy: the learner replays each env's rows in chunks of this many slots, each "
        "from the state the sampler stored at its start (truncated backpropagation through time); "
        "0 = each env's whole rows of the batch",
    )
    hidden_sizes: tuple[int, ...] = Field((400, 300), min_length=1, description="trunk widths")
    activation: Literal["tanh", "relu"] = Field("tanh", description="hidden activation")
    log_std: Literal["state", "parameter"] = Field(
        "state",
        description="log-std head: state-dependent (the paper's) or a free vector (sb3's choice)",
    )
    init: Literal["torch", "orthogonal"] = Field(
        "torch",
        description="weight init: PyTorch's default, or orthogonal with gain √2 (trunks), 0.01 (policy "
        "heads) and 1 (value head), as sb3 and OpenAI baselines do",
    )
    log_std_min: float = Field(-20.0, description="log-std clamp, low")
    log_std_max: float = Field(2.0, description="log-std clamp, high")
    log_std_init: float = Field(
        0.0,
        description="the first policy's log σ in every action dimension (the log-std head's bias "
        "or the free vector); 0 = σ 1, a wide start (sb3's `log_std_init`)",
    )
    value_lr: float = Field(1e-3, gt=0, description="Adam learning rate of the value net")
    value_epochs: int = Field(5, ge=1, description="value-fit epochs per iteration")
    value_minibatch: int = Field(256, ge=1, description="value-fit minibatch")
    value_matmul: Literal["float32", "bfloat16", "auto"] = Field(
        "float32",
        description="value fit: hidden-to-hidden matmuls in bfloat16 (mixed precision) or float32; "
        "auto: bfloat16 where the CPU has AMX or AVX-512 BF16, else float32 (emulated bfloat16 is "
        "slower than float32)",
    )
    concurrent_value_fit: bool = Field(
        False,
        description="fit V in a second Python thread during the policy step (same numbers); it pays with "
        "a second core for the learner (rollout.learner_cpus ≥ 1 and one torch thread per process, "
        "as Ray trials run) when the two take similar time, e.g. fvp_fraction 0.1",
    )
    value_target: Literal["returns", "lambda_returns"] = Field(
        "returns",
        description="V regresses the paper's rewards-to-go R̂, or the λ-returns Â + V (lower variance)",
    )
    value_normalization: bool = Field(
        True,
        description="fit V on running-standardised returns, PopArt-preserved (false: the paper's raw fit)",
    )
    value_norm_rate: float = Field(
        0.1, gt=0, le=1, description="per-batch rate of the running return stats"
    )
    value_norm_preserve: bool = Field(
        True,
        description="value_normalization: rescale the head as the stats move so that V(s) is kept "
        "(PopArt); false: the head's normalised output is kept and V moves with the stats, so a "
        "return mean that jumps by many σ asks no large correction of the net",
    )
    aux_epochs: int = Field(
        0,
        ge=0,
        description="a recurrent policy: epochs of an auxiliary phase after each update, in which the cell "
        "and a linear head regress the cluster's offset from the UAV and its length (labels from the critic's "
        "privileged inputs, training only) under a KL penalty that keeps the policy (phasic policy "
        "gradient); 0 = off. Needs env.critic_position and env.critic_center",
    )
    aux_lr: float = Field(1e-3, gt=0, description="Adam step of the auxiliary phase")
    aux_clone_weight: float = Field(
        1.0,
        ge=0,
        description="β of the auxiliary phase's loss MSE + β·KL(π_before ‖ π) (nats per slot)",
    )
    aux_owns_cell: bool = Field(
        False,
        description="with aux_epochs: the auxiliary phase alone trains the recurrent cell, and "
        "TRPO's step moves the rest of the policy. The trust region bounds the policy's KL, not "
        "the cell's: where the trunk barely reads the cell's output, a natural-gradient step on "
        "the cell is long, and it undoes what the auxiliary phase fitted",
    )
    aux_clones_policy: bool = Field(
        False,
        description="with aux_epochs: the phase's Adam also moves the trunk and the heads, on the "
        "KL term alone (phasic policy gradient's auxiliary phase), so that the policy keeps its "
        "actions while the cell's output changes under it; false: it moves the cell and the "
        "label head only, and the KL can only hold the cell back",
    )
    aux_posterior_weight: float = Field(
        0.0,
        ge=0,
        description="policy histogram: weight of the cross-entropy −Σ_k t_k·log w_k of the "
        "posterior w at the true offset's cells t (bilinear over the four nearest) in the "
        "auxiliary loss (nats per slot). An MSE on the posterior's mean alone lets the posterior "
        "collapse on one wrong cell, where its gradient vanishes; this one does not. 0 = off",
    )
    aux_minibatch_chunks: int = Field(
        50, ge=1, description="BPTT chunks per minibatch of the auxiliary phase"
    )
    max_nonfinite_updates: int = Field(
        3,
        ge=0,
        description="consecutive updates rejected for a NaN or infinite number (batch, advantages, "
        "gradient, curvature) before the trial fails with an error naming it; 0 = never fail",
    )

    @model_validator(mode="after")
    def _consistent(self) -> TRPOConfig:
        if self.log_std_min >= self.log_std_max:
            raise ValueError("log_std_min must be below log_std_max")
        if not self.log_std_min <= self.log_std_init <= self.log_std_max:
            raise ValueError("log_std_init must lie within [log_std_min, log_std_max]")
        if self.policy != "mlp" and self.fvp != "double_backprop":
            raise ValueError(
                f"policy {self.policy}: the analytic FVP is for feed-forward trunks; set fvp: "
                "double_backprop"
            )
        for name in ("aux_owns_cell", "aux_clones_policy"):
            if getattr(self, name) and not self.aux_epochs:
                raise ValueError(f"{name}: the auxiliary phase is off; set aux_epochs")
        if self.histogram_mode and self.policy != "histogram":
            raise ValueError(
                f"histogram_mode: policy {self.policy} has no posterior; set policy: histogram"
            )
        if self.aux_epochs and self.policy == "mlp":
            raise ValueError(
                "aux_epochs: the auxiliary phase trains a recurrent state; set policy: gru, lstm or "
                "histogram"
            )
        return self


class RolloutConfig(_Frozen):
    """Sampling: who steps the envs (spec §6)."""

    env_id: str = Field("uavbs/UAVBS-v0", description="gymnasium id; any Box-action env works")
    num_workers: int = Field(1, ge=1, description="Ray rollout actors per trial")
    num_envs_per_worker: int = Field(
        20,
        ge=1,
        description="envs each worker steps as one batch; the default 20 × 500 steps makes the paper's "
        "batch of N = 10 000 twenty whole episodes of T = 500 (Algorithm 1)",
    )
    sample_timeout_s: float = Field(
        300.0, gt=0, description="a worker slower than this is restarted"
    )
    max_worker_restarts: int = Field(
        3, ge=0, description="restarts per worker before the trial fails"
    )
    # Sampling and learning alternate within a trial, so half a CPU each keeps one trial
    # on one core and lets two trials share a 2-core laptop.
    worker_cpus: float = Field(0.5, gt=0, description="Ray CPUs reserved per rollout worker")
    learner_cpus: float = Field(
        0.5, gt=0, description="Ray CPUs reserved for the learner (and trial driver)"
    )

    @property
    def learner_actor_cpus(self) -> float:
        """The learner actor's share of `learner_cpus`, less the trial driver's `DRIVER_CPUS`."""
        return max(self.learner_cpus - DRIVER_CPUS, DRIVER_CPUS)


DRIVER_CPUS = 0.01  # Ray CPUs of a trial's driver loop (Tune's trainable), out of learner_cpus


class EvalConfig(_Frozen):
    """Deterministic evaluation episodes (spec §6)."""

    eval_every: int = Field(
        50, ge=0, description="iterations between evaluations; 0 = only at the end"
    )
    episodes: int = Field(2, ge=1, description="mean-action episodes per evaluation")
    seed: int = Field(10_000, ge=0, description="held-out seed of the evaluation envs")


class CheckpointConfig(_Frozen):
    """Trial checkpoints (spec §6)."""

    checkpoint_every: int = Field(25, ge=1, description="iterations between checkpoints")


class _Sections(_Frozen):
    """The sections of a trial; an experiment file has them too, as the base of its grid."""

    seed: int = Field(
        0,
        ge=0,
        description="trial seed; every stream derives from it (a grid over `seed` overrides it)",
    )
    env: EnvConfig = Field(default_factory=EnvConfig)
    trpo: TRPOConfig = Field(default_factory=TRPOConfig)
    rollout: RolloutConfig = Field(default_factory=RolloutConfig)
    evaluation: EvalConfig = Field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = Field(default_factory=CheckpointConfig)


class TrialConfig(_Sections):
    """Everything one (config, seed) training run needs."""

    @model_validator(mode="after")
    def _consistent(self) -> TrialConfig:
        envs = self.rollout.num_workers * self.rollout.num_envs_per_worker
        if self.trpo.batch_size < envs or self.trpo.batch_size % envs:
            raise ValueError(
                f"trpo.batch_size ({self.trpo.batch_size}) must be a positive multiple of the {envs} envs that "
                "step in parallel (rollout.num_workers × num_envs_per_worker), so the batch splits exactly"
            )
        if self.env.shaping_weight > 0 and self.env.shaping_gamma != self.trpo.gamma:
            raise ValueError(
                f"env.shaping_gamma ({self.env.shaping_gamma}) must equal trpo.gamma ({self.trpo.gamma}): "
                "potential-based shaping keeps the optimal policy only with the learner's discount"
            )
        uavbs_env = self.rollout.env_id == RolloutConfig.model_fields["env_id"].default
        if self.trpo.aux_epochs and not uavbs_env:
            raise ValueError("trpo.aux_epochs: the auxiliary labels exist in the uavbs env only")
        if self.trpo.policy == "histogram" and not (
            uavbs_env
            and self.env.observe_odometry
            and self.env.history == 1
            and not (self.env.observe_belief or self.env.observe_position)
        ):
            raise ValueError(
                "trpo.policy histogram reads the uavbs env's RSS of one slot and its odometry: set "
                "env.observe_odometry true, env.history 1, env.observe_belief and "
                "env.observe_position false"
            )
        seen = self.env.critic_position or self.env.observe_position
        if self.trpo.aux_epochs and not (seen and self.env.critic_center):
            raise ValueError(
                "trpo.aux_epochs: the auxiliary labels are the cluster's offset from the UAV; set "
                "env.critic_position and env.critic_center (privileged inputs, training only)"
            )
        steps, T = self.trpo.batch_size // envs, self.env.max_steps
        if steps % T and self.trpo.batch_size < T:
            raise ValueError(
                f"trpo.batch_size ({self.trpo.batch_size}) is neither whole episodes ({envs} envs × "
                f"{steps} steps, env.max_steps {T}) nor large enough to hold every phase of one: a batch "
                f"needs N ≥ T = {T} to stagger the envs' phases, or steps per env a multiple of T"
            )
        return self


def format_validation_error(err: ValidationError, source: str, model: type[BaseModel]) -> str:
    """One readable message per problem: `source: field.path: what is wrong`."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"] if not str(p).startswith(("function-", "literal")))
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            parent = _model_at(model, e["loc"][:-1])
            hint = difflib.get_close_matches(str(e["loc"][-1]), list(parent.model_fields), n=1)
            msg = "unknown key" + (f" (did you mean '{hint[0]}'?)" if hint else "")
            msg += f"; valid keys: {', '.join(parent.model_fields)}"
        elif "input" in e and e["type"] not in ("missing",):
            msg = f"{msg} (got {e['input']!r})"
        lines.append(f"{source}: {loc or '<top>'}: {msg}")
    return "\n".join(lines)


def _model_at(model: type[BaseModel], loc: tuple[Any, ...]) -> type[BaseModel]:
    for part in loc:
        field = model.model_fields.get(str(part))
        ann = getattr(field, "annotation", None)
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            model = ann
    return model


def build(model: type[BaseModel], data: dict[str, Any], source: str) -> Any:
    """Validate `data` into `model`, raising `ConfigError` that names `source` and the field."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source, model)) from None


def env_config(**kwargs: Any) -> EnvConfig:
    """`EnvConfig` from keyword arguments (those of `gymnasium.make`)."""
    return build(EnvConfig, kwargs, "env argument")


# ---------------------------------------------------------------- experiments (YAML)


class ExperimentConfig(_Sections):
    """One YAML file: a name, base trial settings (the sections) and a grid of dotted-path overrides."""

    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$", description="experiment folder name")
    grid: dict[str, list[Any]] = Field(default_factory=dict, description="dotted path -> values")
    max_concurrent_trials: int = Field(0, ge=0, description="0 = as many as the CPUs allow")
    trial_retries: int = Field(
        2, ge=0, description="Tune retries of a failed trial (from checkpoint)"
    )

    def base(self) -> dict[str, Any]:
        return self.model_dump(include=set(_Sections.model_fields))


def set_dotted(data: dict[str, Any], path: str, value: Any) -> None:
    node = data
    parts = path.split(".")
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{path}: '{p}' is not a section")
    node[parts[-1]] = value


def _check_path(path: str, source: str) -> None:
    model: type[BaseModel] = TrialConfig
    for i, part in enumerate(path.split(".")):
        if part not in model.model_fields:
            hint = difflib.get_close_matches(part, list(model.model_fields), n=1)
            where = ".".join(path.split(".")[:i]) or "<top>"
            raise ConfigError(
                f"{source}: grid.{path}: names no field ('{part}' is not in {where}"
                + (f"; did you mean '{hint[0]}'?" if hint else "")
                + ")"
            )
        ann = model.model_fields[part].annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            model = ann


def expand_grid(exp: ExperimentConfig, source: str) -> list[tuple[dict[str, Any], TrialConfig]]:
    """The Cartesian product of the grid: [(grid point {path: value}, validated TrialConfig)]."""
    keys = list(exp.grid)
    for k in keys:
        _check_path(k, source)
        if not exp.grid[k]:
            raise ConfigError(f"{source}: grid.{k}: empty list (give at least one value)")
    trials = []
    for values in itertools.product(*(exp.grid[k] for k in keys)) if keys else [()]:
        point = dict(zip(keys, values, strict=True))
        data = exp.base()
        for k, v in point.items():
            set_dotted(data, k, v)
        label = ", ".join(f"{k}={v}" for k, v in point.items()) or "base"
        trials.append((point, build(TrialConfig, data, f"{source} [trial {label}]")))
    return trials


def parse_override(text: str) -> tuple[str, Any]:
    """`key=value` from the command line; the value is read as YAML (numbers, lists, bools)."""
    import yaml

    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected key=value")
    key, raw = text.split("=", 1)
    try:
        return key.strip(), yaml.safe_load(raw)
    except yaml.YAMLError as err:
        raise ConfigError(f"--set {key}: value is not valid YAML: {err}") from None


def differences(a: Any, b: Any, path: str = "") -> list[str]:
    """The dotted paths at which two nested dicts (e.g. two dumped configs) differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b), key=str):
            out += differences(a.get(key), b.get(key), f"{path}.{key}" if path else str(key))
        return out
    return [] if a == b else [path or "<top>"]


def load_experiment(path: str | Path, overrides: list[str] | None = None) -> ExperimentConfig:
    """Read and validate one YAML experiment file (safe loader), applying `--set` overrides."""
    import yaml

    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise ConfigError(f"{source}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{source}: not valid YAML: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top, got {type(data).__name__}")
    for text in overrides or []:
        key, value = parse_override(text)
        head, _, axis = key.partition(".")
        if head == "grid" and axis:  # a grid axis is a dotted path itself: grid.env.radio=[…]
            _check_path(axis, f"{source} (--set)")
            grid = data.get("grid")
            data["grid"] = {**(grid if isinstance(grid, dict) else {}), axis: value}
            continue
        if head not in ExperimentConfig.model_fields:
            _check_path(key, f"{source} (--set)")
        set_dotted(data, key, value)
    exp = build(ExperimentConfig, data, source)
    expand_grid(exp, source)  # every trial validates before anything runs
    return exp
