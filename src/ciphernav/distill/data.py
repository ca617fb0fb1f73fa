"""Distillation data: observations from the teacher's flights and the teacher's outputs on them.

The teacher flies `collect_envs` training worlds (of the built-in world, or another `EnvFactory`
such as PyFlyt's, at most its `max_envs` at once) in lockstep (world seeds `collect_seed + e`
for episode e, far below the reserved evaluation seeds). Each episode draws a noise level from
`noise_levels` (Gaussian noise added to the executed action) and, at every step, may start a
burst of `burst_min..burst_max` steps of one random action; so a share of the steps lies off
the teacher's own path. Each stored observation carries the teacher's labels at that
observation, whatever action was executed: its 512-d features (BatchNorm in eval mode), its
64-d latent (after the shared tanh trunk) and its deterministic action clip(mean, -1, 1).

File (`np.savez_compressed`): obs uint8 (N, 1, 50, 150), features float16 (N, 512), latent
float32 (N, 64), action float32 (N, 2), episode int32 (N,), perturbed bool (N,), holdout bool
(N,) (whole episodes), plus `meta` (a JSON string).
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.progress import Progress

from ciphernav.config import DistillConfig, SimConfig, to_dict
from ciphernav.models.student import ConvPolicyNet
from ciphernav.sim.evaluation import BUILTIN, EVAL_SEED_BASE, EnvFactory

DATA_VERSION = 1


@dataclass
class Dataset:
    obs: np.ndarray
    features: np.ndarray
    latent: np.ndarray
    action: np.ndarray
    episode: np.ndarray
    perturbed: np.ndarray
    holdout: np.ndarray
    meta: dict[str, Any]

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def split(self, holdout: bool) -> Dataset:
        idx = np.flatnonzero(self.holdout == holdout)
        return self.subset(idx)

    def first_commands(self, k: int) -> Dataset:
        """The same steps with each plan label cut to its first `k` commands (2 k values):
        data labelled with long plans also trains shorter ones."""
        if not 1 <= 2 * k <= self.action.shape[1]:
            raise ValueError(f"the labels hold {self.action.shape[1] // 2} commands, not {k}")
        return replace(self, action=self.action[:, :2 * k])

    def subset(self, idx: np.ndarray) -> Dataset:
        return Dataset(self.obs[idx], self.features[idx], self.latent[idx], self.action[idx],
                       self.episode[idx], self.perturbed[idx], self.holdout[idx], self.meta)


@torch.no_grad()
def teacher_labels(net: ConvPolicyNet, obs: np.ndarray, batch: int = 512
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(features, latent, action) of `net` (eval mode) on uint8 observations."""
    net.eval()
    fs, zs, acts = [], [], []
    for i in range(0, len(obs), batch):
        x = torch.as_tensor(obs[i:i + batch]).float() / 255.0
        z, f = net.latent_and_features(x)
        fs.append(f.numpy())
        zs.append(z.numpy())
        acts.append(torch.clamp(net.action_net(z), -1, 1).numpy())
    return np.concatenate(fs), np.concatenate(zs), np.concatenate(acts)


class Perturbation:
    """The perturbations of collection: a noise level per episode (Gaussian noise on the flown
    command) and, at every step, a chance to start a burst of one random command."""

    def __init__(self, cfg: DistillConfig, rng: np.random.Generator, n_envs: int) -> None:
        self.cfg, self.rng = cfg, rng
        self.noise = np.zeros(n_envs)
        self.burst_left = np.zeros(n_envs, np.int64)
        self.burst_action = np.zeros((n_envs, 2))
        self._perturbed = np.zeros(n_envs, bool)

    def start(self, e: int) -> None:
        """A new episode in slot `e`: draw its noise level, end any burst."""
        self.noise[e] = self.rng.choice(np.asarray(self.cfg.noise_levels, float))
        self.burst_left[e] = 0

    def perturbed(self, e: int) -> bool:
        """Whether slot `e`'s last `apply` changed the command (noise or a burst)."""
        return bool(self._perturbed[e])

    def apply(self, e: int, action: np.ndarray) -> np.ndarray:
        """The command slot `e` flies instead of `action` (maybe starting a burst)."""
        cfg, a = self.cfg, np.asarray(action, np.float64)
        if self.burst_left[e] == 0 and self.rng.random() < cfg.burst_prob:
            self.burst_left[e] = self.rng.integers(cfg.burst_min, cfg.burst_max + 1)
            self.burst_action[e] = self.rng.uniform(-1, 1, 2)
        self._perturbed[e] = self.noise[e] > 0 or self.burst_left[e] > 0
        if self.burst_left[e] > 0:
            self.burst_left[e] -= 1
            return self.burst_action[e].copy()
        if self.noise[e] > 0:
            return a + self.rng.normal(0, self.noise[e], 2)
        return a


def holdout_episodes(episode: np.ndarray, fraction: float, rng: np.random.Generator
                     ) -> tuple[np.ndarray, int]:
    """Which steps are held out (whole episodes, a `fraction` of them), and how many episodes."""
    episodes = np.unique(episode)
    n_hold = max(1, int(round(fraction * len(episodes)))) if len(episodes) > 1 else 0
    held = rng.choice(episodes, n_hold, replace=False) if n_hold else np.array([], np.int32)
    return np.isin(episode, held), n_hold


def training_world(cfg: DistillConfig, episode: int) -> int:
    """The world seed of collection episode `episode` (training seeds stay below the
    evaluation seeds; a collection that would reach them is refused)."""
    seed = cfg.collect_seed + episode
    if seed >= EVAL_SEED_BASE:
        raise ValueError("collection seeds must stay below the evaluation seeds")
    return seed


def collection_worlds(cfg: DistillConfig, sim: SimConfig, world: EnvFactory,
                      steps: int) -> list[Any]:
    """The environments a collection of `steps` observations flies at once: `cfg.collect_envs`,
    no more than `steps` or than `world` allows."""
    n_envs = max(1, min(cfg.collect_envs, steps, world.max_envs or steps))
    return [world.make(sim) for _ in range(n_envs)]


def collect(
    teacher: ConvPolicyNet, steps: int, cfg: DistillConfig | None = None,
    sim: SimConfig | None = None, progress: bool = True, world: EnvFactory = BUILTIN,
) -> Dataset:
    """Fly `teacher` in `world` until `steps` observations are stored; see the module
    docstring."""
    cfg = cfg or DistillConfig()
    sim = sim or SimConfig(difficulty=cfg.difficulty)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    rng = np.random.default_rng(cfg.collect_seed)
    envs = collection_worlds(cfg, sim, world, steps)
    n_envs = len(envs)
    next_episode = 0
    ep_id = np.zeros(n_envs, np.int64)
    shake = Perturbation(cfg, rng, n_envs)
    obs_shape = envs[0].observation_space.shape
    assert obs_shape is not None
    obs = np.zeros((n_envs, *obs_shape), np.uint8)

    def start(e: int) -> None:
        nonlocal next_episode
        obs[e] = envs[e].reset(seed=training_world(cfg, next_episode))[0]
        ep_id[e] = next_episode
        shake.start(e)
        next_episode += 1

    for e in range(n_envs):
        start(e)
    out_obs = np.zeros((steps, *obs.shape[1:]), np.uint8)
    out_feat = np.zeros((steps, teacher.arch["features_dim"]), np.float16)
    out_lat = np.zeros((steps, teacher.latent_dim), np.float32)
    out_act = np.zeros((steps, teacher.arch["action_dim"]), np.float32)
    out_ep = np.zeros(steps, np.int32)
    out_pert = np.zeros(steps, bool)
    n = 0
    with Progress(disable=not progress) as bar:
        task = bar.add_task("collect", total=steps)
        while n < steps:
            take = min(n_envs, steps - n)
            feat, lat, act = teacher_labels(teacher, obs[:take])
            for e in range(take):
                out_obs[n], out_ep[n] = obs[e], ep_id[e]
                out_feat[n], out_lat[n], out_act[n] = feat[e], lat[e], act[e]
                a = shake.apply(e, act[e])
                out_pert[n] = shake.perturbed(e)
                n += 1
                o, _, term, trunc, _ = envs[e].step(np.clip(a, -1, 1))
                obs[e] = o
                if term or trunc:
                    start(e)
            bar.update(task, completed=n)
    for env in envs:
        env.close()
    holdout, n_hold = holdout_episodes(out_ep, cfg.holdout_fraction, rng)
    meta = {
        "data_version": DATA_VERSION, "steps": int(steps),
        "episodes": int(len(np.unique(out_ep))),
        "holdout_episodes": int(n_hold), "holdout_steps": int(holdout.sum()),
        "perturbed_share": float(out_pert.mean()), "collect_seed": cfg.collect_seed,
        "noise_levels": list(cfg.noise_levels), "burst_prob": cfg.burst_prob,
        "burst_len": [cfg.burst_min, cfg.burst_max], "sim": to_dict(sim), "world": world.name,
    }
    return Dataset(out_obs, out_feat, out_lat, out_act, out_ep, out_pert, holdout, meta)


def save_dataset(ds: Dataset, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, obs=ds.obs, features=ds.features, latent=ds.latent,
                        action=ds.action, episode=ds.episode, perturbed=ds.perturbed,
                        holdout=ds.holdout, meta=np.array(json.dumps(ds.meta)))
    return path


def _data_file(path: str | Path) -> Path:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no distillation data at {path}: make it with `ciphernav collect`")
    return path


def load_dataset(path: str | Path) -> Dataset:
    path = _data_file(path)
    with np.load(path) as z:
        missing = {"obs", "features", "latent", "action", "episode", "holdout", "meta"} - set(z)
        if missing:
            raise ValueError(f"{path} is not distillation data: no {', '.join(sorted(missing))}")
        meta = json.loads(str(z["meta"]))
        if meta.get("data_version") != DATA_VERSION:
            raise ValueError(f"{path} has data version {meta.get('data_version')}, "
                             f"expected {DATA_VERSION}: collect it again")
        return Dataset(z["obs"], z["features"], z["latent"], z["action"], z["episode"],
                       z["perturbed"], z["holdout"], meta)


def _rows(path: str | Path) -> int:
    """Rows of a data file, read from the header of its `episode` array only."""
    with zipfile.ZipFile(path) as zf, zf.open("episode.npy") as f:
        fmt = np.lib.format
        header = (fmt.read_array_header_1_0 if fmt.read_magic(f) == (1, 0)
                  else fmt.read_array_header_2_0)
        shape, _, _ = header(f)
    return int(shape[0])


def load_datasets(paths: Sequence[str | Path]) -> Dataset:
    """Several collected files as one: episode ids offset so they stay distinct, each file's
    held-out episodes kept held out. Filled one file at a time (memory: the joined data plus
    one file). The files must come from the same simulator settings and teacher shapes."""
    return _join(paths, (None,))[0]


def load_split(paths: Sequence[str | Path]) -> tuple[Dataset, Dataset]:
    """(training, held-out) steps of one or several collected files, as `load_datasets(paths)`
    then `.split(False)`, `.split(True)` would give them, but each part filled file by file:
    memory is the two parts plus one file, not the joined data beside its two copies (19.3 GB
    at 1.08M steps)."""
    train, hold = _join(paths, (False, True))
    return train, hold


def _part_rows(path: str | Path, part: bool | None) -> int:
    """Rows of a data file (part None) or of its training / held-out part."""
    path = _data_file(path)
    if part is None:
        return _rows(path)
    with np.load(path) as z:
        if "holdout" not in z.files:
            raise ValueError(f"{path} is not distillation data: no holdout")
        return int(np.count_nonzero(z["holdout"] == part))


def _join(paths: Sequence[str | Path], parts: Sequence[bool | None]) -> list[Dataset]:
    """The steps of `paths` joined, one Dataset per part (None: every step; False/True: the
    training / held-out steps), filled one file at a time."""
    if not paths:
        raise ValueError("no distillation data given")
    if len(paths) == 1:
        ds = load_dataset(paths[0])
        return [ds if part is None else ds.split(part) for part in parts]
    sizes = [sum(_part_rows(p, part) for p in paths) for part in parts]
    names = ("obs", "features", "latent", "action", "episode", "perturbed", "holdout")
    outs: list[dict[str, np.ndarray]] = [{} for _ in parts]
    at = [0] * len(parts)
    metas: list[dict[str, Any]] = []
    sim, world, offset, steps, holdout_steps, perturbed = None, "builtin", 0, 0, 0, 0
    for p in paths:
        ds = load_dataset(p)
        if not outs[0]:
            for out, n in zip(outs, sizes):
                out.update({k: np.zeros((n, *getattr(ds, k).shape[1:]), getattr(ds, k).dtype)
                            for k in names})
            sim, world = ds.meta.get("sim"), ds.meta.get("world", "builtin")
        if ds.meta.get("sim") != sim:
            raise ValueError(f"{p} was collected with other simulator settings than {paths[0]}")
        here = ds.meta.get("world", "builtin")
        if here != world:
            raise ValueError(f"{p} was collected in the {here} world, {paths[0]} in the "
                             f"{world} world: join data of one world")
        for k in names:
            if getattr(ds, k).shape[1:] != outs[0][k].shape[1:]:
                raise ValueError(f"{p}: {k} has shape {getattr(ds, k).shape[1:]} per step, "
                                 f"{paths[0]} has {outs[0][k].shape[1:]}")
        for j, part in enumerate(parts):
            piece = ds if part is None else ds.split(part)
            n = len(piece)
            for k in names:
                outs[j][k][at[j]:at[j] + n] = getattr(piece, k)
            outs[j]["episode"][at[j]:at[j] + n] += offset
            at[j] += n
        offset += int(ds.episode.max()) + 1
        steps += len(ds)
        holdout_steps += int(ds.holdout.sum())
        perturbed += int(ds.perturbed.sum())
        metas.append({"file": str(p), **{k: v for k, v in ds.meta.items() if k != "sim"}})
        del ds
    meta = {
        "data_version": DATA_VERSION, "steps": steps,
        "episodes": sum(m["episodes"] for m in metas),
        "holdout_episodes": sum(m["holdout_episodes"] for m in metas),
        "holdout_steps": holdout_steps,
        "perturbed_share": perturbed / steps, "sim": sim, "world": world, "parts": metas,
    }
    return [Dataset(**out, meta=meta) for out in outs]
