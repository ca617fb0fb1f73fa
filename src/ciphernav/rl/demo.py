"""The plaintext demo: fly the shipped teacher through one evaluation world, save a GIF."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
from rich.console import Console

from ciphernav.provenance import write_json
from ciphernav.rl.policies import load_batch_policy
from ciphernav.sim.evaluation import evaluation_seed
from ciphernav.sim.obstacle_nav import ObstacleNavEnv


def shipped_teacher() -> Path:
    """The teacher shipped in the package."""
    return Path(str(resources.files("ciphernav") / "assets" / "teacher.zip"))


def fly_episode(policy_path: Path, seed: int, gif: Path | None) -> dict:
    """One evaluation episode; every frame rendered into `gif` when given."""
    act = load_batch_policy(policy_path)
    env = ObstacleNavEnv(render_mode="rgb_array" if gif else None)
    obs, info = env.reset(seed=evaluation_seed(seed, 0))
    frames = [env.render()] if gif else []
    total, steps, done = 0.0, 0, False
    while not done:
        action = act(obs[None])[0]
        obs, reward, term, trunc, info = env.step(action)
        total += reward
        steps += 1
        done = term or trunc
        if gif:
            frames.append(env.render())
    if gif:
        gif.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimsave(gif, [np.asarray(f) for f in frames], duration=0.1, loop=0)
    return {"steps": steps, "success": bool(info["is_success"]),
            "collision": bool(info["collision"]), "return": total,
            "distance": info["distance"]}


def fly_plain_demo(out: Path, seed: int, console: Console) -> dict:
    """Fly the shipped teacher and report; writes demo.gif and demo.json under `out`."""
    policy = shipped_teacher()
    console.print(f"[bold]ciphernav demo[/]: flying the shipped teacher ({policy.name}) "
                  f"through evaluation world {seed} (plaintext)")
    result = fly_episode(policy, seed, out / "demo.gif")
    write_json(out / "demo.json", {**result, "policy": str(policy), "seed": seed})
    verdict = "reached the goal" if result["success"] else "crashed"
    console.print(f"{verdict} after {result['steps']} steps, {result['distance']:.1f} m; "
                  f"GIF: {out / 'demo.gif'}, figures: {out / 'demo.json'}")
    return result
