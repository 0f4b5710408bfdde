"""The `orca` crowd in the physics world: a symmetric head-on pair passes without touching and arrives; a pedestrian
walking at a parked robot goes around it alone (the robot is non-reactive); a wall is avoided; `socnav run --crowd
orca` runs shipped scenarios."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from socnav.cli import main
from socnav.crowds import OrcaCrowd, crowd_names, make_crowd
from socnav.episode import Episode
from socnav.rollout import Parked, run_episode
from socnav.scenario import CrowdSpec, PedestrianSpec, RobotSpec, Scenario, Wall, WorldSpec

REPO = Path(__file__).resolve().parents[1]


def plaza(*peds: PedestrianSpec, robot_at: tuple[float, float] = (0.0, -40.0), walls: tuple[Wall, ...] = (),
          duration: float = 20.0) -> Scenario:
    return Scenario(robot=RobotSpec(start=robot_at, goal=(0.0, -45.0)),
                    world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0), walls=walls), pedestrians=peds,
                    duration=duration, crowd=CrowdSpec(model="orca", robot_visibility=1.0))


def min_gap(ep: Episode, i: int, j: int) -> float:
    both = ep.ped_active[:, i] & ep.ped_active[:, j]
    d = np.linalg.norm(ep.ped_states[both, i, :2] - ep.ped_states[both, j, :2], axis=1)
    return float(d.min() - ep.ped_radius[i] - ep.ped_radius[j])


def test_orca_is_registered() -> None:
    assert "orca" in crowd_names() and isinstance(make_crowd("orca"), OrcaCrowd)


def test_symmetric_head_on_pair_passes_without_contact_in_the_physics_world() -> None:
    sc = plaza(PedestrianSpec(start=(-5.0, 0.02), goal=(5.0, 0.02)), PedestrianSpec(start=(5.0, -0.02),
                                                                                    goal=(-5.0, -0.02)))
    ep = run_episode(sc, Parked(), make_crowd("orca"), seed=0)
    assert ep.contacts.a.size == 0  # no touch at all (pedestrians, robot, walls)
    assert min_gap(ep, 0, 1) >= -1e-3  # centres never closer than the radii's sum (1 mm: physics rounding)
    p = ep.ped_states[:, :, :2]
    both = ep.ped_active[:, 0] & ep.ped_active[:, 1]
    assert np.allclose(p[both, 0], -p[both, 1], atol=1e-6)  # the mirror symmetry survives the physics
    assert np.abs(p[both, 0, 1]).max() > 0.1  # they sidestepped
    assert not ep.ped_active[-1].any()  # both arrived and left


def test_pedestrian_goes_around_a_parked_robot_without_contact() -> None:
    sc = plaza(PedestrianSpec(start=(-5.0, 0.05), goal=(5.0, 0.05)), robot_at=(0.0, 0.0))
    ep = run_episode(sc, Parked(), make_crowd("orca"), seed=0)
    assert ep.contacts.a.size == 0
    gap = np.linalg.norm(ep.ped_states[ep.ped_active[:, 0], 0, :2], axis=1) - 0.25 - 0.3
    assert gap.min() >= -1e-3 and not ep.ped_active[-1].any()


def test_wall_is_avoided_without_contact() -> None:
    """Aiming past the wall's end at an angle, the pedestrian slides along the wall and round its end; aiming
    straight through it, it stops in front of it (ORCA is local: nothing plans a way round)."""
    wall = Wall("bar", ((0.0, -2.0), (0.0, 2.0)), closed=False)
    sc = plaza(PedestrianSpec(start=(-5.0, 0.3), goal=(5.0, 3.0)), walls=(wall,), duration=30.0)
    ep = run_episode(sc, Parked(), make_crowd("orca"), seed=0)
    assert ep.contacts.a.size == 0 and not ep.ped_active[-1].any()
    sc = plaza(PedestrianSpec(start=(-5.0, 0.3), goal=(5.0, 0.3)), walls=(wall,), duration=30.0)
    ep = run_episode(sc, Parked(), make_crowd("orca"), seed=0)
    x = ep.ped_states[ep.ped_active[:, 0], 0, 0]
    assert ep.contacts.a.size == 0 and x.max() < -0.3 and x.max() > -0.35  # stopped 0.25 + 0.05 + 0.01 m short


def test_socnav_run_with_the_orca_crowd_on_shipped_scenarios(tmp_path: Path) -> None:
    scen = tmp_path / "scen"
    scen.mkdir()
    for name in ("crossing_medium", "intersection_wes"):  # an open plaza and one with walls, cut to 6 s
        text = (REPO / "scenarios" / f"{name}.toml").read_text()
        text = "\n".join("duration = 6.0" if line.startswith("duration =") else line for line in text.splitlines())
        (scen / f"{name}.toml").write_text(text + "\n")
    out = tmp_path / "run"
    assert main(["run", str(scen), "--crowd", "orca", "--seeds", "0", "--out", str(out), "--no-progress"]) == 0
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 2 and {r["crowd"] for r in rows} == {"orca"}
