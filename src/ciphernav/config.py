"""Configuration: frozen dataclasses with defaults that work, saved as JSON beside what they made.

Each stage owns one dataclass here. `to_dict`/`from_dict` round-trip them through JSON and
refuse unknown keys, so a typo in a saved or hand-written config is an error, not a default.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")

DIFFICULTIES = ("easy", "medium", "hard")
# The SimConfig fields that shape the reward and nothing else (success does not depend on them).
REWARD_TERMS = ("progress_reward", "collision_penalty", "goal_bonus", "jerk_penalty",
                "clearance_penalty", "clearance_distance")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """The built-in obstacle world (`ciphernav/ObstacleNav-v0`). Lengths in metres, time in s."""

    difficulty: str = "medium"
    goal_distance: float = 60.0
    corridor_half_width: float = 6.0
    ceiling: float = 5.0
    start_height: float = 2.5
    forward_speed: float = 4.0
    max_lateral_speed: float = 3.0
    max_vertical_speed: float = 2.0
    velocity_time_constant: float = 0.3
    dt: float = 0.1
    max_steps: int = 400
    drone_radius: float = 0.3
    camera_fov_deg: float = 90.0
    max_depth: float = 20.0
    frame_size: int = 50
    stack: int = 3
    obstacle_free_start: float = 8.0
    progress_reward: float = 0.1
    collision_penalty: float = 10.0
    goal_bonus: float = 10.0
    jerk_penalty: float = 0.05
    clearance_penalty: float = 0.1
    clearance_distance: float = 1.0

    def __post_init__(self) -> None:
        if self.difficulty not in DIFFICULTIES:
            raise ValueError(
                f"unknown difficulty {self.difficulty!r}: choose one of {', '.join(DIFFICULTIES)}"
            )
        for name in ("goal_distance", "corridor_half_width", "ceiling", "forward_speed", "dt",
                     "max_depth", "drone_radius"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.start_height < self.ceiling:
            raise ValueError("start_height must lie between the floor (0) and the ceiling")
        if self.frame_size < 8 or self.stack < 1 or self.max_steps < 1:
            raise ValueError("frame_size >= 8, stack >= 1 and max_steps >= 1 are required")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO for the teacher (Stable-Baselines3). Defaults reach the issue's success target."""

    timesteps: int = 400_000
    n_envs: int = 8
    n_steps: int = 256
    batch_size: int = 256
    n_epochs: int = 5
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    log_std_init: float = -0.5
    seed: int = 0
    difficulty: str = "medium"
    eval_episodes: int = 100
    # One thread: OpenMP's barrier spinning collapses throughput when another job shares the
    # two cores, and rollouts already run in parallel worker processes.
    torch_threads: int = 1
    checkpoint_every: int = 50_000
    # PPO's last iterate is not its best: keep the checkpoint that flies best on validation
    # worlds (evaluation seed VALIDATION_SEED), never on the reported ones.
    validation_episodes: int = 100
    # Learning rate decays linearly from `learning_rate` to this over the run (None: constant).
    learning_rate_final: float | None = None
    # Continue from this teacher (a `ciphernav train` zip) instead of a fresh policy ("": fresh).
    init: str = ""
    # Train in the delayed world (`sim.delayed`): each action is a plan of `plan` commands that
    # arrives `latency` seconds after its observation; timesteps then count decisions. A
    # one-command `init` teacher grows its action head to the plan (every step its action).
    plan: int = 1
    latency: float = 0.0
    # With `init`: start the policy's exploration log std here (None: the teacher's). Under
    # latency the noise of a plan's steps cannot be corrected before the next plan arrives.
    init_log_std: float | None = None
    # Keep BatchNorm's running statistics fixed, and normalise PPO's updates with them, instead
    # of re-estimating them from this run's minibatches (`rl.policy.TeacherPolicy`). For
    # fine-tuning in another world: in PyFlyt, re-estimation alone (learning rate 1e-12,
    # 5,120 steps) took the shipped teacher from 0.89 to 0.82 of 100 worlds.
    freeze_norm: bool = False
    # With `init`: first train the value head alone for this many steps (every other weight,
    # the log std and BatchNorm fixed), so that the critic has learnt this world's returns
    # before its errors reach the trunk it shares with the actor. Not among `timesteps`, and
    # no checkpoint is taken during it.
    critic_warmup: int = 0
    # The value loss trains the value head alone: the extractor and trunk it shares with the
    # actor learn from the actor's loss only (`rl.policy.SharedTrunkExtractor.critic_detached`),
    # so that a critic still wrong about a new world cannot rewrite the features the policy
    # flies by.
    detach_critic: bool = False
    # A curriculum over difficulty: the training worlds take these difficulties in turn (world
    # i gets entry i mod their number), e.g. ("medium", "hard") for half the rollouts among
    # denser obstacles; () trains at `difficulty`. Validation and evaluation fly `difficulty`.
    train_difficulties: tuple[str, ...] = ()
    # Reward terms of the training worlds that differ from SimConfig's (REWARD_TERMS only, e.g.
    # {"clearance_penalty": 0.3}); validation and evaluation count successes, which no reward
    # term changes.
    train_rewards: dict[str, float] = dataclasses.field(default_factory=dict)
    # An entropy schedule: the entropy bonus decays linearly from `ent_coef` at the start to
    # this at the end of the run (None: `ent_coef` throughout), so that early updates keep
    # exploring and late ones settle.
    ent_coef_final: float | None = None

    def __post_init__(self) -> None:
        unknown = [d for d in self.train_difficulties if d not in DIFFICULTIES]
        if unknown:
            raise ValueError(f"unknown training difficulty {unknown[0]!r}: choose among "
                             f"{', '.join(DIFFICULTIES)}")
        for name, value in self.train_rewards.items():
            if name not in REWARD_TERMS:
                raise ValueError(f"{name!r} is not a reward term: choose among "
                                 f"{', '.join(REWARD_TERMS)}")
            if not (value > 0 if name == "clearance_distance" else value >= 0):
                raise ValueError(f"reward term {name} must be >= 0 (clearance_distance > 0), "
                                 f"got {value}")
        if self.learning_rate <= 0:
            raise ValueError(f"learning_rate must be positive, got {self.learning_rate}")
        final = self.learning_rate_final
        if final is not None and not 0 <= final <= self.learning_rate:
            raise ValueError(f"learning_rate_final must lie in [0, learning_rate "
                             f"{self.learning_rate}], got {final}")
        if not self.ent_coef >= 0:
            raise ValueError(f"ent_coef must be >= 0, got {self.ent_coef}")
        ent_final = self.ent_coef_final
        if ent_final is not None and not 0 <= ent_final <= self.ent_coef:
            raise ValueError(f"ent_coef_final must lie in [0, ent_coef {self.ent_coef}], "
                             f"got {ent_final}")
        if self.timesteps < 1 or self.n_envs < 1 or self.plan < 1:
            raise ValueError("timesteps >= 1, n_envs >= 1 and plan >= 1 are required")
        if not self.latency >= 0:
            raise ValueError(f"latency must be >= 0 seconds, got {self.latency}")
        if self.critic_warmup < 0 or (self.critic_warmup and not self.init):
            raise ValueError(f"critic_warmup must be >= 0 and needs init (a teacher to keep "
                             f"while its critic learns), got {self.critic_warmup}")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as a plain dict (JSON-ready)."""
    return dataclasses.asdict(cfg)


def from_dict(cls: type[T], data: dict[str, Any]) -> T:
    """Build `cls` from `data`, refusing keys the dataclass does not have."""
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} option(s): {', '.join(unknown)}")
    return cls(**data)


def save(cfg: Any, path: str | Path) -> Path:
    """Save a config as JSON next to what it produced."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({type(cfg).__name__: to_dict(cfg)}, indent=2) + "\n")
    return path


def load(cls: type[T], path: str | Path) -> T:
    """Load a config saved by `save`."""
    data = json.loads(Path(path).read_text())
    if cls.__name__ not in data:
        raise ValueError(f"{path} holds no {cls.__name__} (found {', '.join(data)})")
    return from_dict(cls, data[cls.__name__])


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    """Knowledge distillation (teacher -> Student1 -> Student2, action heads, FHE-aware student).

    Collection flies the teacher on training worlds (seeds from `collect_seed`, far below the
    evaluation seeds); a share of steps runs perturbed actions so that students also see states
    off the teacher's path. The held-out split is by episode.
    """

    # data collection
    steps: int = 120_000
    collect_envs: int = 32
    collect_seed: int = 100_000
    noise_levels: tuple[float, ...] = (0.0, 0.15, 0.35)
    burst_prob: float = 0.03
    burst_min: int = 3
    burst_max: int = 12
    holdout_fraction: float = 0.15
    # students
    filters: int = 32
    kernel: int = 8
    stride: int = 4
    batch_size: int = 256
    learning_rate: float = 1e-3
    weight_decay: float = 0.0
    student1_epochs: int = 6
    student2_epochs: int = 12
    student2_action_weight: float = 5.0
    # Student2 shapes (linear width, trunk hidden width) tried; the cheapest reaching r2_target
    # on the held-out split is kept.
    student2_candidates: tuple[tuple[int, int], ...] = ((256, 64), (128, 64), (64, 64), (64, 32))
    r2_target: float = 0.955
    # action heads (the paper's 3-layer network for the library's post-processing)
    head_hidden: int = 32
    head_epochs: int = 30
    head_range: float = 1.8
    head_range_weight: float = 1.0
    # FHE-aware student (models.fhe_student): its conv, fc1 width and whether it has fc2 + act3
    fhe_filters: int = 20
    fhe_kernel: int = 8
    fhe_stride: int = 4
    fhe_hidden: int = 64
    fhe_fc2: bool = True
    fhe_epochs: int = 16
    fhe_action_weight: float = 5.0
    fhe_range_weight: float = 0.1
    # Plans (the real-time flight): `fhe_plan` commands per answer (1: one action), and the
    # FHE-aware student to start from ("": a fresh network); its head grows to the plan.
    fhe_plan: int = 1
    fhe_init: str = ""
    # Which plan steps the action loss fits: the first `fhe_plan_focus` commands of each plan
    # weigh 1, the rest `fhe_plan_tail_weight` (0: every step weighs 1). A drone whose answers
    # land m steps late flies steps m..2m-1 of each plan and catches up over 0..m-1, so the
    # tail beyond the next answer is flown only when one is late.
    fhe_plan_focus: int = 0
    fhe_plan_tail_weight: float = 0.2
    # evaluation
    eval_episodes: int = 100
    eval_library_action: bool = True  # also fly each student with the library's action
    # closed-loop evaluation also at this latency (seconds; 0: lockstep only)
    eval_latency: float = 0.0
    seed: int = 0
    # One thread: OpenMP's barrier spinning collapses throughput on the two shared cores.
    torch_threads: int = 1
    difficulty: str = "medium"

    def __post_init__(self) -> None:
        if self.fhe_plan_focus < 0:
            raise ValueError(f"fhe_plan_focus must be >= 0 (0: every plan step weighs 1), got "
                             f"{self.fhe_plan_focus}")
        if self.fhe_plan_focus > self.fhe_plan:
            raise ValueError(f"fhe_plan_focus {self.fhe_plan_focus} is past the plan's "
                             f"{self.fhe_plan} commands: give at most {self.fhe_plan}")
        if not 0.0 <= self.fhe_plan_tail_weight <= 1.0:
            raise ValueError(f"fhe_plan_tail_weight must be in [0, 1], got "
                             f"{self.fhe_plan_tail_weight}")


@dataclasses.dataclass(frozen=True)
class CKKSConfig:
    """CKKS parameter choice for `fhe.compile` (ring, scaling and bootstrapping are derived).

    `ring_dim` 0 picks the smallest ring that holds the Program's modulus chain at
    `security_level`; the scaling size is then the largest in [min, max] that keeps that ring,
    and the first modulus is scaling + `headroom_bits` (at most 60). `threads`: OpenMP threads
    OpenFHE uses in `fhe.evaluation` (0: OpenMP's default, all cores unless OMP_NUM_THREADS).
    `max_depth` (tests, with `ring_dim`): the chain length of a bootstrapping context; deeper
    Programs get bootstraps (0: the longest chain the ring holds at `security_level`).
    `max_key_bytes`: the evaluation keys (relinearisation + rotations) a Program may need; a
    deep Program whose keys would exceed it trades scaling bits (down to
    `key_budget_scaling_bits`) for fewer key-switching digits, which shrink every key. 29 bits
    is the floor measured to work: the trained Student2 (depth 44, ring 2^16) runs at 29 bits
    (layer MAE <= 0.0047); at 28 bits and depth 46 OpenFHE refused to decode its first layer
    ("approximation error is too high"). A chain that fits no ring up to `max_ring_dim` at
    `min_scaling_bits` is tried at that floor too before the compiler resorts to bootstrapping.
    `max_layer_keys` > 0: each linear layer's BSGS split uses at most that many baby and giant
    rotation keys where one exists (more key switches, fewer keys), for evaluations that hold
    one layer's keys at a time (`fhe.keystore`); client and server must compile alike.
    `lazy_key_bytes`: the largest evaluation key set for which linear layers sum their giant
    steps lazily (`fhe.kernels.linear`: fewer key switches, one key per giant, which a server
    holds per drone); larger key sets keep Horner's giant chain.
    """

    security_level: str = "HEStd_128_classic"
    ring_dim: int = 0
    max_ring_dim: int = 65536
    min_scaling_bits: int = 33
    max_scaling_bits: int = 50
    headroom_bits: int = 12
    threads: int = 0
    max_depth: int = 0
    max_key_bytes: int = 12 * 2**30
    key_budget_scaling_bits: int = 29
    max_layer_keys: int = 0
    lazy_key_bytes: int = 2**30


@dataclasses.dataclass(frozen=True)
class ExportConfig:
    """How a trained network becomes a Program (`ciphernav.pipeline`, every command that exports).

    Calibration flies the model on the first `calibration_episodes` training-side worlds
    (seeds 100,000 on, never evaluated on) and keeps every `calibration_every`-th frame; the
    activation intervals come from those frames. A ReLU becomes the shallowest comparator whose
    mean error on them is at most `relu_target_mae` (larger: fewer levels, smaller keys, less
    exact), its scale the largest |input| times `margin`; `relu_equalize` first puts narrow
    channels on their own scale (`export.equalize`: the same function and a shallower
    comparator, but a lower R2 against torch, so off). A tanh's calibrated range is widened
    by `tanh_margin` before a polynomial is fitted to within `tanh_tolerance` (wider: deeper,
    and more held-out inputs stay inside). The same settings rebuild the same Program.
    """

    relu_target_mae: float = 0.005
    relu_equalize: bool = False
    margin: float = 1.1
    tanh_margin: float = 1.1
    tanh_tolerance: float = 1e-3
    calibration_episodes: int = 12
    calibration_every: int = 3

    def __post_init__(self) -> None:
        for name in ("relu_target_mae", "tanh_tolerance"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        for name in ("margin", "tanh_margin"):
            if not getattr(self, name) >= 1.0:
                raise ValueError(f"{name} must be >= 1 (it widens a calibrated range), got "
                                 f"{getattr(self, name)}")
        for name in ("calibration_episodes", "calibration_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


@dataclasses.dataclass(frozen=True)
class ServerConfig:
    """The encrypted navigation server (`ciphernav serve`).

    `models_dir` "" serves the Programs shipped in the package. `drones_file` is the allow-list
    of enrolled drones (`serve.wire.identity`; required: the server serves no one else) and
    `identity_file` the server's own Ed25519 identity ("" : `server_identity.json` beside the
    allow-list, made on first start). The caps bound what one client can make the server hold:
    live sessions (in all and per drone), bytes of one request body, bytes of evaluation keys
    per session, per drone and in total (keys dominate memory: 347 MiB per session for the
    shipped FHE-aware student at ring 2^14 with 35 rotations), bytes of bodies in flight (in
    all and per drone), concurrent key uploads, and each drone's request rate (a token bucket
    of `drone_request_burst` refilled at `drone_requests_per_second`). A body must keep
    arriving (`read_idle_seconds`) at `min_upload_bytes_per_second` or better; a signed request
    head must be within `clock_skew_seconds` of the server's clock.
    `plaintext_cache_bytes` bounds the layers' encoded weights each model keeps from start-up
    on (`fhe.execute.prepare`), so that no request pays for encoding them; 0 encodes them at
    every use. `allow_insecure_params` admits Programs compiled below 128-bit security (tests
    only).
    """

    host: str = "127.0.0.1"
    port: int = 8765
    models_dir: str = ""
    drones_file: str = ""
    identity_file: str = ""
    max_sessions: int = 8
    max_sessions_per_drone: int = 2
    session_idle_seconds: float = 600.0
    max_act_body_bytes: int = 64 * 2**20
    max_key_upload_bytes: int = 3 * 2**30
    max_total_key_bytes: int = 8 * 2**30
    max_key_bytes_per_drone: int = 4 * 2**30
    max_inflight_bytes: int = 4 * 2**30
    max_inflight_bytes_per_drone: int = 3 * 2**30 + 64 * 2**20
    max_concurrent_uploads: int = 4
    read_idle_seconds: float = 10.0
    min_upload_bytes_per_second: float = 2**20
    drone_requests_per_second: float = 20.0
    drone_request_burst: int = 40
    clock_skew_seconds: float = 60.0
    plaintext_cache_bytes: int = 2 * 2**30
    allow_insecure_params: bool = False

    def __post_init__(self) -> None:
        for name in ("max_sessions", "max_sessions_per_drone", "session_idle_seconds",
                     "max_act_body_bytes", "max_key_upload_bytes", "max_total_key_bytes",
                     "max_key_bytes_per_drone", "max_inflight_bytes",
                     "max_inflight_bytes_per_drone", "max_concurrent_uploads",
                     "read_idle_seconds", "min_upload_bytes_per_second",
                     "drone_requests_per_second", "drone_request_burst", "clock_skew_seconds"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.plaintext_cache_bytes < 0:
            raise ValueError(f"plaintext_cache_bytes must be >= 0, got "
                             f"{self.plaintext_cache_bytes}")
        if not 0 <= self.port < 65536:
            raise ValueError(f"port must be in [0, 65535], got {self.port}")


@dataclasses.dataclass(frozen=True)
class FleetConfig:
    """A fleet of server replicas under Ray Serve (`ciphernav serve --replicas N`).

    `replicas` processes, each with its own OpenFHE context and `threads` OpenMP threads (and
    as many Ray CPUs). `ray_address` "" starts a local Ray instance of `local_cpus` CPUs (0:
    the machine's, at least replicas x threads) and `object_store_bytes` of shared memory, and
    stops it on exit; an address ("HOST:PORT" of `ray start --head`) joins that cluster, which
    must answer within `connect_timeout_seconds`. `key_store` is the session store's directory
    ("" : `fleet_store/` beside the allow-list), shared by every replica (a shared filesystem
    across machines); `store_key_file` the 0600 file of the key that seals its secrets ("" :
    `fleet_store.key` beside the allow-list; made if absent). Ray checks each replica every
    `health_check_period_seconds` and replaces one that fails or dies; a replica serves at
    most `max_ongoing_requests` requests at once.
    """

    replicas: int = 2
    threads: int = 1
    ray_address: str = ""
    local_cpus: int = 0
    object_store_bytes: int = 256 * 2**20
    key_store: str = ""
    store_key_file: str = ""
    connect_timeout_seconds: float = 5.0
    health_check_period_seconds: float = 2.0
    health_check_timeout_seconds: float = 10.0
    max_ongoing_requests: int = 16

    def __post_init__(self) -> None:
        for name in ("replicas", "threads", "connect_timeout_seconds",
                     "health_check_period_seconds", "health_check_timeout_seconds",
                     "max_ongoing_requests"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.local_cpus < 0:
            raise ValueError(f"local_cpus must be >= 0, got {self.local_cpus}")
        if self.object_store_bytes < 80 * 2**20:
            raise ValueError("object_store_bytes must be at least 80 MiB (Ray's minimum is "
                             f"75 MiB), got {self.object_store_bytes}")


AIRSIM_DEPTH_IMAGES = ("DepthPerspective", "DepthPlanar")


@dataclasses.dataclass(frozen=True)
class AirSimConfig:
    """The AirSim adapter (`ciphernav/AirSimNav-v0`): which simulator, vehicle and camera to use.

    `vehicle` and `camera` are names from the simulator's settings.json ("" is its default
    vehicle). `depth_image` is the depth the camera reports: distance along the ray
    (DepthPerspective) or along the optical axis (DepthPlanar, what the built-in world's camera
    sees). With `pause_stepping` the simulation stands still between steps and runs exactly one
    control period per step (simPause/simContinueForTime), so an episode does not depend on how
    fast the policy answers; without it the drone flies in real time. `connect_timeout` bounds
    the first probe of the address, so that a missing simulator is an error, not a hang;
    `rpc_timeout` bounds every later call (take-off included).
    """

    host: str = "127.0.0.1"
    port: int = 41451
    vehicle: str = ""
    camera: str = "front_center"
    depth_image: str = "DepthPerspective"
    pause_stepping: bool = True
    connect_timeout: float = 3.0
    rpc_timeout: float = 30.0

    def __post_init__(self) -> None:
        if self.depth_image not in AIRSIM_DEPTH_IMAGES:
            raise ValueError(f"unknown depth_image {self.depth_image!r}: choose one of "
                             f"{', '.join(AIRSIM_DEPTH_IMAGES)}")
        if not 0 < self.port < 65536:
            raise ValueError(f"port must be in [1, 65535], got {self.port}")
        for name in ("connect_timeout", "rpc_timeout"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
