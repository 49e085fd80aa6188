"""Draw the Dubins car scene from above: pillars, start, goal and the best route found each way.

Everything is read from the scene itself: the pillars (geoms matching the task file's
``obstacles.prefixes``) from the compiled MjModel, start, goal and cost weights from
``models/dubins_car.toml``. The two routes' control sequences (``ROUTES``) are rolled out with
C MuJoCo (``mj_step``, ctrl = [4, 0, w]), and each state's clearance is C MuJoCo's exact
``mj_geomDistance``, independent of MJX. Prints cost and clearance per route and saves
``docs/dubins_scene.png``.

The routes were found by a sampling search (cross-entropy method, 4096 samples x 120
iterations, hard feasibility, restricted to paths that cross the route's gate) followed by a
penalised gradient refinement with 0.01 m of required clearance, on the analytic recursion
x_{t+1} = x_t + [4 cos th_t, 4 sin th_t, w_t] 0.1 that the model reproduces to 5e-5 m.

Usage: ``python scripts/draw_dubins_scene.py [--out PATH]``
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: the figure is only ever saved
import matplotlib.pyplot as plt  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TASK_FILE = ROOT / "models" / "dubins_car.toml"

# Yaw-rate sequences w_0..w_19 (rad/s), rounded to 1e-3 (the clearances below hold after rounding).
ROUTES = {
    "A: narrow gap, hard right at the start": [
        -4.712,
        -3.088,
        0.059,
        0.086,
        0.109,
        0.139,
        0.18,
        0.238,
        0.322,
        0.443,
        0.568,
        -4.007,
        -0.089,
        -0.011,
        0.003,
        0.01,
        0.01,
        -0.01,
        -0.145,
        -0.524,
    ],
    "B: up the corridor, around the spine": [
        -3.085,
        0.625,
        0.78,
        0.935,
        1.039,
        -1.334,
        -0.391,
        1.297,
        -1.697,
        1.621,
        -1.157,
        1.875,
        -4.453,
        -4.712,
        -4.712,
        -2.012,
        -0.033,
        -0.001,
        -0.003,
        -0.026,
    ],
}


def load_scene() -> tuple[mujoco.MjModel, dict]:
    """The compiled model and the parsed task file."""
    task = tomllib.loads(TASK_FILE.read_text())
    model = mujoco.MjModel.from_xml_path(str(TASK_FILE.parent / task["model"]))
    return model, task


def pillars(model: mujoco.MjModel, prefixes: list[str]) -> list[tuple[str, float, float, float]]:
    """(name, x, y, radius) of every obstacle geom; all must be vertical capsules on the world
    body."""
    out = []
    for g in range(model.ngeom):
        name = model.geom(g).name
        if not any(name.startswith(p) for p in prefixes):
            continue
        axis = np.zeros(9)
        mujoco.mju_quat2Mat(axis, model.geom_quat[g])
        if (
            model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE
            or model.geom_bodyid[g] != 0
            or abs(axis[8]) < 1 - 1e-9
        ):
            raise ValueError(f"{name}: a top view draws static vertical capsules only")
        x, y, _ = model.geom_pos[g]
        out.append((name, float(x), float(y), float(model.geom_size[g, 0])))
    return out


def roll_out(model: mujoco.MjModel, task: dict, yaw_rates) -> tuple[np.ndarray, np.ndarray]:
    """States (T+1, 3) [x, y, yaw] for t = 0..T and the smallest car-pillar distance (T,) of states
    1..T."""
    data = mujoco.MjData(model)
    data.qpos[:] = task["start"]["qpos"]
    data.qvel[:] = task["start"]["qvel"]
    ctrl = np.zeros(model.nu)
    for name, value in task["fixed_controls"].items():
        ctrl[model.actuator(name).id] = value
    yaw_rate = model.actuator("yaw_rate").id
    car = model.geom("car_geom").id
    obstacles = [model.geom(name).id for name, *_ in pillars(model, task["obstacles"]["prefixes"])]
    states, clearance = [data.qpos.copy()], []
    for w in yaw_rates:
        ctrl[yaw_rate] = w
        data.ctrl[:] = ctrl
        mujoco.mj_step(model, data)
        mujoco.mj_kinematics(model, data)  # mj_step leaves the geom poses of the pre-step state
        states.append(data.qpos.copy())
        clearance.append(
            min(mujoco.mj_geomDistance(model, data, car, g, 10.0, None) for g in obstacles)
        )
    return np.array(states), np.array(clearance)


def trajectory_cost(task: dict, states: np.ndarray, yaw_rates) -> float:
    """The task file's cost: sum_{t=1..T} |q_t - q*|^2_Q + sum_t R w_t^2 (qvel weights are zero)."""
    cost = task["cost"]
    error = states[1:] - np.asarray(cost["qpos_target"])
    effort = np.sum(np.square(yaw_rates)) * cost["control_weight"][0]
    return float(np.sum(error**2 * np.asarray(cost["qpos_weight"])) + effort)


def draw(out: Path) -> None:
    model, task = load_scene()
    car_radius = float(model.geom_size[model.geom("car_geom").id, 0])
    fig, ax = plt.subplots(figsize=(7, 7))
    for name, x, y, r in pillars(model, task["obstacles"]["prefixes"]):
        # The dashed ring is the pillar grown by the car's radius: the car's centre must stay
        # outside.
        ax.add_patch(plt.Circle((x, y), r + car_radius, fill=False, ls="--", lw=0.8, color="0.55"))
        ax.add_patch(plt.Circle((x, y), r, color="0.45"))
        ax.annotate(
            name.removeprefix("pillar_"),
            (x, y),
            ha="center",
            va="center",
            fontsize=6,
            color="white",
        )
    for (label, yaw_rates), colour in zip(ROUTES.items(), ["tab:blue", "tab:orange"]):
        states, clearance = roll_out(model, task, yaw_rates)
        cost = trajectory_cost(task, states, yaw_rates)
        print(
            f"{label}: cost {cost:.2f}, min clearance {clearance.min():.4f} m, final state "
            f"{np.round(states[-1], 3)}"
        )
        ax.plot(
            states[:, 0],
            states[:, 1],
            ".-",
            color=colour,
            lw=1.5,
            ms=5,
            label=f"{label} (cost {cost:.1f})",
        )
    x0, y0, yaw0 = task["start"]["qpos"]
    gx, gy, _ = task["cost"]["qpos_target"]
    ax.plot([x0, gx], [y0, gy], ":", color="0.3", lw=1, label="straight line (blocked)")
    ax.plot(x0, y0, "o", color="tab:green", ms=9, label="start (0, 0), heading +y")
    ax.arrow(
        x0,
        y0,
        0.6 * np.cos(yaw0),
        0.6 * np.sin(yaw0),
        width=0.03,
        color="tab:green",
        length_includes_head=True,
    )
    ax.plot(gx, gy, "*", color="tab:red", ms=15, label=f"goal ({gx:g}, {gy:g})")
    ax.set(xlim=(-2.2, 7.5), ylim=(-1.5, 8.0), xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax.set_title("Dubins car in clutter: v = 4, T = 20, dt = 0.1 (dots: states)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=7)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    print(f"saved {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "dubins_scene.png")
    draw(parser.parse_args().out)


if __name__ == "__main__":
    main()
