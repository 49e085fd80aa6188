"""Pictures of the scenes arm_reach, cartpole_swingup and pusher: docs/scenes/<scene>.png.

Each picture is MuJoCo's own offscreen render (``mujoco.Renderer``, headless through EGL: run
with ``MUJOCO_GL=egl``) from the scene's first camera, at the task file's start state. If
benchmarks/results/scenes/tuning.json holds the seed-0 episode of the chosen settings
(``scripts/tune_scenes.py seeds``), its executed path is drawn over it: dots for the tracked
points (fingertip; pole tip; pusher and ball), and the final state as a translucent ghost of
the moving geoms.

Usage: ``MUJOCO_GL=egl python scripts/draw_scenes.py [SCENE ...]``
"""

from __future__ import annotations

import argparse
import json
import os
import tomllib
from pathlib import Path

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "scenes"
# Points drawn along the executed path: (kind, name, rgba), and the dots' radius (m).
TRACKS = {
    "arm_reach": [("site", "fingertip", (0.95, 0.75, 0.1, 0.9))],
    "cartpole_swingup": [("site", "tip", (0.85, 0.2, 0.2, 0.9))],
    "pusher": [
        ("body", "pusher", (0.2, 0.45, 0.85, 0.9)),
        ("body", "object", (0.95, 0.6, 0.1, 0.9)),
    ],
}
DOT = {"arm_reach": 0.008, "cartpole_swingup": 0.02, "pusher": 0.008}


def _add(scene: mujoco.MjvScene, geom_type, size, pos, mat, rgba) -> None:
    """Append one decorative geom to the render scene (ignored when the scene is full)."""
    if scene.ngeom >= scene.maxgeom:
        return
    mujoco.mjv_initGeom(
        scene.geoms[scene.ngeom],
        geom_type,
        np.asarray(size, float),
        np.asarray(pos, float),
        np.asarray(mat, float).ravel(),
        np.asarray(rgba, np.float32),
    )
    scene.ngeom += 1


def _ghost(scene, model, data) -> None:
    """The moving bodies' visible geoms at ``data``'s pose, translucent."""
    for g in range(model.ngeom):
        if model.body_weldid[model.geom_bodyid[g]] == 0 or model.geom_rgba[g, 3] == 0:
            continue
        rgba = model.geom_rgba[g].copy()
        rgba[3] = 0.35
        _add(
            scene,
            model.geom_type[g],
            model.geom_size[g],
            data.geom_xpos[g],
            data.geom_xmat[g],
            rgba,
        )


def _track(scene, model, data, path, tracks, radius) -> None:
    """Dots of ``radius`` at the tracked points of every state of ``path`` (S+1, nq)."""
    for qpos in path:
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        for kind, name, rgba in tracks:
            pos = data.site(name).xpos if kind == "site" else data.body(name).xpos
            _add(scene, mujoco.mjtGeom.mjGEOM_SPHERE, [radius, 0, 0], pos, np.eye(3), rgba)


def draw(name: str, episode: dict | None) -> Path:
    """Render ``name`` (with ``episode``'s path if given) into docs/scenes/<name>.png."""
    from PIL import Image, ImageDraw

    task = tomllib.loads((ROOT / "models" / f"{name}.toml").read_text())
    model = mujoco.MjModel.from_xml_path(str(ROOT / "models" / task["model"]))
    data = mujoco.MjData(model)
    data.qpos[:] = task["start"]["qpos"]
    mujoco.mj_forward(model, data)
    renderer = mujoco.Renderer(model, 600, 800)
    renderer.update_scene(data, camera=0)
    caption = f"{name}: start state"
    if episode is not None:
        path = np.asarray(episode["path"])
        final = mujoco.MjData(model)
        final.qpos[:] = path[-1]
        mujoco.mj_forward(model, final)
        _ghost(renderer.scene, model, final)
        _track(renderer.scene, model, mujoco.MjData(model), path, TRACKS[name], DOT[name])
        outcome = (
            f"goal at MPC step {episode['steps_to_goal']}"
            if episode["success"]
            else "goal not reached"
        )
        caption += (
            f"; seed 0, sigma {episode['sigma']}, T {episode['horizon']}: {outcome} "
            f"(dots: executed path, ghost: last state)"
        )
    image = Image.fromarray(renderer.render())
    ImageDraw.Draw(image).text((10, 10), caption, fill=(255, 255, 255))
    OUT.mkdir(parents=True, exist_ok=True)
    out = OUT / f"{name}.png"
    image.save(out)
    renderer.close()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenes", nargs="*", default=list(TRACKS))
    args = parser.parse_args()
    if "MUJOCO_GL" not in os.environ:
        raise SystemExit("set MUJOCO_GL=egl (or osmesa) to render without a display")
    results = OUT / "tuning.json"
    seeds = json.loads(results.read_text()).get("seeds", {}) if results.exists() else {}
    for name in args.scenes:
        rows = seeds.get(name, {}).get("rows", [])
        episode = next((r for r in rows if r["seed"] == 0 and "path" in r), None)
        print(f"saved {draw(name, episode)}")


if __name__ == "__main__":
    main()
