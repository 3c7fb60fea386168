"""Scenes: procedural floor plans, shoebox rooms and the JSON scene format.

A `Scene` carries its 0.5 m navigability graph (`scene.graph()` -> positions, edges).
"""

from __future__ import annotations

from os import PathLike

from savn import _sim

Scene = _sim.Scene

LAYOUT_KINDS = ("apartment", "office", "hotel", "room")


def shoebox(
    width: float,
    depth: float,
    height: float,
    absorption: float = 0.2,
    scattering: float = 0.0,
    grid_size: float = 0.5,
    agent_radius: float = 0.15,
) -> Scene:
    """One rectangular room [0, width] x [0, depth] x [0, height] metres with uniform energy
    `absorption` and `scattering` in every octave band on all six surfaces."""
    return _sim.scene_shoebox(width, depth, height, absorption, scattering, grid_size, agent_radius)


def generate(
    kind: str = "apartment",
    seed: int = 0,
    id: str | None = None,
    grid_size: float = 0.5,
    agent_radius: float = 0.15,
) -> Scene:
    """A procedural layout (`apartment`, `office`, `hotel` or `room`) from a seed."""
    return _sim.scene_generate(kind, seed, id, grid_size, agent_radius)


def load(path: str | PathLike, grid_size: float = 0.5, agent_radius: float = 0.15) -> Scene:
    """Loads and validates a JSON scene file (format in docs/scene-format.md)."""
    return _sim.scene_load(str(path), grid_size, agent_radius)


def from_json(text: str, grid_size: float = 0.5, agent_radius: float = 0.15) -> Scene:
    """Parses and validates a JSON scene string."""
    return _sim.scene_from_json(text, grid_size, agent_radius)
