"""`ciphernav train`, `ciphernav evaluate`, `ciphernav latency-sweep`."""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.console import Console

from ciphernav.cli.options import CATCH_UP
from ciphernav.cli.worlds import (
    AIRSIM_CAMERA,
    AIRSIM_HOST,
    AIRSIM_PORT,
    AIRSIM_VEHICLE,
    ENV,
    unavailable,
    world_errors,
    world_named,
)
from ciphernav.config import DIFFICULTIES, AirSimConfig, PPOConfig, SimConfig
from ciphernav.sim.latency import DEFAULT_LATENCIES, Latency, LatencyError

ASSETS = Path(__file__).resolve().parents[1] / "assets"

console = Console()

STRAIGHT_NAME = "straight"  # `evaluate --policy straight`: no model, never steer


def reward_terms(pairs: list[str]) -> dict[str, float]:
    """`--train-reward TERM=VALUE` options as a dict; PPOConfig checks the names."""
    terms = {}
    for pair in pairs:
        name, _, value = pair.partition("=")
        try:
            terms[name.strip()] = float(value)
        except ValueError:
            raise typer.BadParameter(f"{pair!r} is not TERM=NUMBER (e.g. clearance_penalty=0.3)",
                                     param_hint="--train-reward") from None
    return terms


def train_cmd(
    out: Path = typer.Option(..., "--out", help="run folder, e.g. runs/NAME"),
    timesteps: int = typer.Option(PPOConfig.timesteps, help="PPO environment steps"),
    n_envs: int = typer.Option(None, help=f"parallel worlds (processes); default "
                               f"{PPOConfig.n_envs}, 1 in AirSim (one vehicle)"),
    seed: int = typer.Option(PPOConfig.seed),
    difficulty: str = typer.Option(PPOConfig.difficulty, help="/".join(DIFFICULTIES)),
    eval_episodes: int = typer.Option(PPOConfig.eval_episodes),
    learning_rate: float = typer.Option(PPOConfig.learning_rate, "--learning-rate", min=0.0),
    lr_final: float = typer.Option(None, "--lr-final", min=0.0,
                                   help="decay the learning rate linearly to this (default: "
                                   "constant)"),
    init: Path = typer.Option(None, "--init", help="go on training this teacher zip "
                              "(fine-tuning) instead of a fresh policy"),
    checkpoint_every: int = typer.Option(PPOConfig.checkpoint_every, "--checkpoint-every",
                                         min=1, help="timesteps between the checkpoints that "
                                         "validation chooses from"),
    init_log_std: float = typer.Option(None, "--init-log-std", help="with --init: start "
                                       "the exploration log std here (default: the teacher's)"),
    plan: int = typer.Option(1, "--plan", min=1, help="train in the delayed world with a plan "
                             "of this many commands per decision (timesteps count decisions)"),
    latency: float = typer.Option(0.0, "--latency", min=0.0, help="seconds each decision takes "
                                  "to arrive in the delayed world (0: lockstep)"),
    validation_episodes: int = typer.Option(
        PPOConfig.validation_episodes, min=1, help="worlds each checkpoint flies to pick the "
        "teacher"),
    freeze_norm: bool = typer.Option(False, "--freeze-norm", help="keep BatchNorm's running "
                                     "statistics (e.g. --init's, from another world) while "
                                     "PPO updates"),
    critic_warmup: int = typer.Option(0, "--critic-warmup", min=0, help="with --init: first "
                                      "train only the value head for this many steps"),
    detach_critic: bool = typer.Option(False, "--detach-critic", help="the value loss trains "
                                       "the value head only, not the extractor and trunk the "
                                       "actor shares"),
    train_difficulty: list[str] = typer.Option(
        None, "--train-difficulty", help="a curriculum: the training worlds take these "
        "difficulties in turn (repeat the option, e.g. medium and hard); validation and "
        "evaluation fly --difficulty"),
    train_reward: list[str] = typer.Option(
        None, "--train-reward", help="TERM=VALUE: a reward term of the training worlds (e.g. "
        "clearance_penalty=0.3; repeat the option); success, which validation counts, does "
        "not depend on it"),
    ent_coef: float = typer.Option(PPOConfig.ent_coef, "--ent-coef", min=0.0,
                                   help="PPO's entropy bonus (at the start of the run)"),
    ent_coef_final: float = typer.Option(None, "--ent-coef-final", min=0.0,
                                         help="decay the entropy bonus linearly to this "
                                         "(default: constant)"),
    env: str = ENV,
    airsim_host: str = AIRSIM_HOST,
    airsim_port: int = AIRSIM_PORT,
    airsim_vehicle: str = AIRSIM_VEHICLE,
    airsim_camera: str = AIRSIM_CAMERA,
) -> None:
    """Train the teacher with PPO; writes teacher.zip and train.json under OUT."""
    from ciphernav.rl.train import train

    world = world_named(env, AirSimConfig(host=airsim_host, port=airsim_port,
                                        vehicle=airsim_vehicle, camera=airsim_camera))
    limit = world.max_envs
    if n_envs is None:
        n_envs = PPOConfig.n_envs if limit is None else min(PPOConfig.n_envs, limit)
    if limit is not None and n_envs > limit:
        raise typer.BadParameter(f"the {world.name} world flies at most {limit} env(s) at once",
                                 param_hint="--n-envs")
    if init is not None and not init.is_file():
        raise typer.BadParameter(f"no teacher zip at {init}", param_hint="--init")
    try:
        cfg = PPOConfig(timesteps=timesteps, n_envs=n_envs, seed=seed, difficulty=difficulty,
                        eval_episodes=eval_episodes,
                        validation_episodes=validation_episodes, learning_rate=learning_rate,
                        learning_rate_final=lr_final, init=str(init or ""),
                        plan=plan, latency=latency, checkpoint_every=checkpoint_every,
                        init_log_std=init_log_std, freeze_norm=freeze_norm,
                        critic_warmup=critic_warmup, detach_critic=detach_critic,
                        train_difficulties=tuple(train_difficulty or ()),
                        train_rewards=reward_terms(train_reward or []),
                        ent_coef=ent_coef, ent_coef_final=ent_coef_final)
    except ValueError as exc:
        raise typer.BadParameter(str(exc)) from exc
    try:
        result = train(cfg, out, progress=sys.stdout.isatty(), world=world)
    except world_errors() as exc:
        raise unavailable(env, exc) from exc
    ev, base = result["evaluation"], result["straight_flight"]
    console.print(
        f"teacher: success {ev['success_rate']:.2f} over {ev['episodes']} episodes "
        f"(straight flight {base['success_rate']:.2f}); {result['wall_seconds']:.0f} s -> {out}"
    )


def evaluate_cmd(
    policy: Path = typer.Option(..., "--policy", help="a model file (teacher.zip, student*.pt), "
                                f"or '{STRAIGHT_NAME}' (the baseline that never steers)"),
    episodes: int = typer.Option(100),
    seed: int = typer.Option(0, help="evaluation seed (worlds disjoint from training)"),
    difficulty: str = typer.Option(SimConfig.difficulty, help="/".join(DIFFICULTIES)),
    json_out: Path = typer.Option(None, "--json", help="write the figures here"),
    env: str = ENV,
    airsim_host: str = AIRSIM_HOST,
    airsim_port: int = AIRSIM_PORT,
    airsim_vehicle: str = AIRSIM_VEHICLE,
    airsim_camera: str = AIRSIM_CAMERA,
    latency: str = typer.Option("0", "--latency", help="seconds each decision takes while "
                                "the world moves on (0: lockstep); plan models fly their plans"),
    in_flight: int = typer.Option(1, "--in-flight", min=1, help="decisions in flight at once"),
    catch_up: bool | None = CATCH_UP,
) -> None:
    """Fly a policy over evaluation worlds: success rate, collisions, return, steps."""
    from ciphernav.provenance import write_json
    from ciphernav.rl.policies import load_batch_policy
    from ciphernav.sim.evaluation import evaluate_policy, straight_policy

    lat = _seconds(latency)
    world = world_named(env, AirSimConfig(host=airsim_host, port=airsim_port,
                                        vehicle=airsim_vehicle, camera=airsim_camera))
    act = straight_policy if str(policy) == STRAIGHT_NAME else load_batch_policy(policy)
    try:
        result = evaluate_policy(act, episodes, seed, SimConfig(difficulty=difficulty),
                                 world=world, latency=lat, in_flight=in_flight,
                                 catch_up=catch_up)
    except world_errors() as exc:
        raise unavailable(env, exc) from exc
    if json_out is not None:
        write_json(json_out, {**result, "policy": str(policy), "seed": seed,
                              "difficulty": difficulty, "world": world.name})
    console.print_json(data=result)


def _seconds(text: str) -> Latency:
    """A fixed latency (plaintext flights measure none)."""
    try:
        lat = Latency.parse(text)
    except LatencyError as exc:
        raise typer.BadParameter(str(exc), param_hint="--latency") from None
    if lat.measured:
        raise typer.BadParameter("a plaintext flight measures no latency: give seconds "
                                 "('measured' is for `ciphernav fly` and `demo`)",
                                 param_hint="--latency")
    return lat


def latency_sweep_cmd(
    policy: list[Path] = typer.Option(None, "--policy", help="model files to sweep (repeat); "
                                      "default: the shipped teacher, FHE-aware student and "
                                      "fast plan student (those of assets/pyflyt with --env "
                                      "pyflyt)"),
    latencies: str = typer.Option(",".join(map(str, DEFAULT_LATENCIES)),
                                  help="seconds per decision, comma-separated"),
    episodes: int = typer.Option(100, min=1),
    seed: int = typer.Option(0, help="evaluation seed (worlds disjoint from training)"),
    in_flight: int = typer.Option(1, "--in-flight", min=1, help="decisions in flight at once"),
    catch_up: bool | None = CATCH_UP,
    json_out: Path = typer.Option(..., "--json", help="write the sweep here"),
    png: Path = typer.Option(None, "--png", help="the figure (default: beside the JSON)"),
    env: str = ENV,
) -> None:
    """Success against latency: each policy on the same worlds at each latency (the world
    keeps moving while a decision is computed); JSON and a PNG figure."""
    from ciphernav.provenance import write_json
    from ciphernav.report.figures import new_axes, plot_latency_curves, save
    from ciphernav.rl.latency_sweep import STRAIGHT, curves, latency_sweep

    values = [_seconds(v).of(None) for v in latencies.split(",")]
    world = world_named(env)
    paths = policy or _shipped_policies(env)
    names = {_policy_name(p, paths): p for p in paths}
    try:
        result = latency_sweep(names, values, episodes, seed, in_flight=in_flight,
                               on_point=lambda p: console.print(
                                   f"{p.policy} at {p.latency_seconds:g} s: success "
                                   f"{p.success_rate:.2f} ({p.decisions} decisions)"),
                               world=world, catch_up=catch_up)
    except world_errors() as exc:
        raise unavailable(env, exc) from exc
    lines = curves(result)
    floor = lines.pop(STRAIGHT)[1][0]
    fig, (ax,) = new_axes()
    plot_latency_curves(ax, lines, floor, f"{episodes} evaluation worlds (seed {seed}, {env})")
    figure = save(fig, png or json_out.with_suffix(".png"))
    write_json(json_out, {**result, "figure": str(figure)})
    console.print(f"-> {json_out}, {figure}")


def _shipped_policies(env: str) -> list[Path]:
    """The teacher holding its last command, the FHE-aware student holding its last command
    and the fast plan student, as shipped for `env` (PyFlyt's own, else the built-in world's)."""
    if env == "pyflyt":
        return [ASSETS / "pyflyt" / n for n in ("teacher.zip", "student_fhe.pt",
                                                 "student_fhe_plan20.pt")]
    return [ASSETS / "teacher.zip", ASSETS / "student_fhe.pt",
            ASSETS / "realtime" / "student_fhe_plan20.pt"]


def _policy_name(path: Path, paths: list[Path]) -> str:
    """A policy's label: its file name, with its folder when two share one."""
    same = [p for p in paths if p.name == path.name]
    return path.name if len(same) == 1 else f"{path.parent.name}/{path.name}"


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("evaluate")(evaluate_cmd)
    app.command("latency-sweep")(latency_sweep_cmd)
