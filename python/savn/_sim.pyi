"""Type stubs of `savn._sim`, the Rust core's bindings (crates/savn-sim/src/python/).

Everything here is thin: each call converts its arguments, runs one core function with the GIL
released and converts the result. Errors are the classes below (re-exported by `savn`)."""

from os import PathLike
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

__version__: str

class SavnError(ValueError):
    """Base class of savn's input errors."""

class SceneError(SavnError): ...
class InfeasibleError(SavnError): ...
class ConfigError(SavnError): ...
class DatasetError(SavnError): ...
class ActionError(SavnError): ...
class AudioError(SavnError): ...
class VisionError(SavnError): ...

class InternalError(RuntimeError):
    """An internal invariant failed: a bug in savn, not in the input."""

class Scene:
    """A scene with its navigability graph (immutable, shared with the core)."""

    @property
    def id(self) -> str: ...
    @property
    def kind(self) -> str: ...
    @property
    def ceiling_height(self) -> float: ...
    @property
    def floor_area(self) -> float: ...
    @property
    def num_nodes(self) -> int: ...
    def bounds(self) -> tuple[tuple[float, float], tuple[float, float]]: ...
    def to_json(self) -> str: ...
    def save(self, path: str | PathLike[str]) -> None: ...
    def graph(self) -> dict[str, Any]:
        """`positions` float64 [n, 2], `edges` int64 [m, 2], `grid_size`."""
    def geodesic_from(self, goal: int) -> npt.NDArray[np.float64]: ...
    def shortest_path(self, start: int, goal: int) -> list[int] | None: ...
    def optimal_actions(self, node: int, heading: int, goal: int) -> int | None: ...
    def nearest_node(self, x: float, y: float) -> int: ...

def scene_shoebox(
    width: float,
    depth: float,
    height: float,
    absorption: float = 0.2,
    scattering: float = 0.0,
    grid_size: float = 0.5,
    agent_radius: float = 0.15,
) -> Scene: ...
def scene_generate(
    kind: str,
    seed: int,
    id: str | None = None,
    grid_size: float = 0.5,
    agent_radius: float = 0.15,
) -> Scene: ...
def scene_load(
    path: str | PathLike[str], grid_size: float = 0.5, agent_radius: float = 0.15
) -> Scene: ...
def scene_from_json(text: str, grid_size: float = 0.5, agent_radius: float = 0.15) -> Scene: ...

class SoundBank:
    """A sound bank checked once by the core: class ids [N], optionally clips [N, 16000]."""

    def __init__(
        self,
        class_ids: npt.NDArray[np.int64],
        num_classes: int,
        *,
        clips: npt.NDArray[np.float32] | None = None,
        sample_rate: int = 16000,
    ) -> None: ...
    @property
    def num_clips(self) -> int: ...
    @property
    def num_classes(self) -> int: ...
    @property
    def has_samples(self) -> bool: ...

class BatchSim:
    """N environments stepped in parallel in Rust (next-step autoreset)."""

    def __init__(
        self,
        config_json: str,
        num_envs: int,
        bank: SoundBank,
        keep: npt.NDArray[np.bool_],
        *,
        episodes: str | PathLike[str] | None = None,
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def num_classes(self) -> int: ...
    @property
    def config_json(self) -> str: ...
    def specs(self) -> list[tuple[str, list[int], Literal["float32", "uint8"], float, float]]: ...
    def reset(
        self, seed: int | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]: ...
    def step(
        self, actions: npt.NDArray[np.int64]
    ) -> tuple[
        dict[str, np.ndarray],
        npt.NDArray[np.float32],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        dict[str, np.ndarray],
    ]: ...
    def episode_json(self, i: int) -> str: ...
    def scene_index(self, i: int) -> int: ...
    def scenes(self) -> list[Scene]: ...
    def cache_stats(self) -> dict[str, int] | None: ...

def scene_set(config_json: str, split: str) -> list[Scene]: ...
def generate_dataset(
    config_json: str,
    split: str,
    num: int,
    seed: int,
    bank: SoundBank,
    keep: npt.NDArray[np.bool_],
    path: str | PathLike[str],
    *,
    sound_bank: str,
    sound_split: str,
) -> dict[str, int]: ...
def sample_episodes_json(
    config_json: str,
    split: str,
    num: int,
    seed: int,
    bank: SoundBank,
    keep: npt.NDArray[np.bool_],
    *,
    scene: int | None = None,
) -> str: ...
def load_dataset_json(path: str | PathLike[str]) -> str: ...
def sensor_names() -> list[str]: ...
def check_env_config(config_json: str) -> None: ...
def default_config_json() -> str: ...

class Renderer:
    """An egocentric RGB-D camera over one scene."""

    def __init__(
        self,
        scene: Scene,
        width: int = 64,
        height: int = 64,
        hfov_deg: float = 90.0,
        camera_height: float = 1.5,
    ) -> None: ...
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...
    @property
    def hfov_deg(self) -> float: ...
    @property
    def camera_height(self) -> float: ...
    def render(
        self, x: float, y: float, heading: float, z: float | None = None
    ) -> dict[str, np.ndarray]: ...
    def render_many(
        self,
        x: npt.NDArray[np.float64],
        y: npt.NDArray[np.float64],
        heading: npt.NDArray[np.float64],
        num_threads: int = 0,
        out: dict[str, np.ndarray] | None = None,
    ) -> dict[str, np.ndarray]: ...

def vision_semantic_classes() -> list[str]: ...
def acoustics_rir(
    scene: Scene,
    source_xyz: tuple[float, float, float],
    receiver_xyz: tuple[float, float, float],
    heading_rad: float,
    binaural: bool = True,
    config_json: str | None = None,
) -> npt.NDArray[np.float32]: ...
def acoustics_mix(
    scene: Scene,
    sources_xyz: npt.NDArray[np.float64],
    clips: npt.NDArray[np.float32],
    receiver_xyz: tuple[float, float, float],
    heading_rad: float,
    binaural: bool = True,
    sample_rate: int = 16000,
    config_json: str | None = None,
) -> npt.NDArray[np.float32]: ...
def acoustics_spectrogram(waveform: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]: ...
def acoustics_field(
    scene: Scene, source_xyz: tuple[float, float, float], config_json: str | None = None
) -> npt.NDArray[np.float64]: ...
def acoustics_line_of_sight_itd(
    source_xyz: tuple[float, float, float],
    receiver_xyz: tuple[float, float, float],
    heading_rad: float,
    head_radius: float,
) -> float: ...

class BakeWriter:
    """Writes the bake of one scene (`savn.bake`): `step(k)` traces and writes the next k
    sources, `finish()` renames the complete file into place; `close()` (or dropping an
    unfinished writer) removes its temporary file."""

    def __init__(self, scene: Scene, audio_json: str, source_height: float, dir: str) -> None: ...
    @property
    def path(self) -> str: ...
    @property
    def existed(self) -> bool: ...
    @property
    def total(self) -> int: ...
    @property
    def done(self) -> int: ...
    @property
    def file_bytes(self) -> int: ...
    def step(self, k: int) -> int: ...
    def finish(self) -> str: ...
    def close(self) -> None: ...

def bake_path(scene: Scene, audio_json: str, source_height: float, dir: str) -> tuple[str, bool]:
    """Where the bake of `scene` for these settings lives under `dir`, and whether it is there."""

class AudioRenderer:
    """The batch env's per-step audio over node poses, with an engine and pool of its own."""

    def __init__(
        self,
        scenes: list[Scene],
        clips: npt.NDArray[np.float32],
        config_json: str | None = None,
        num_threads: int = 1,
        source_height: float = 1.5,
    ) -> None: ...
    def render(
        self,
        scene: npt.NDArray[np.uint32],
        receiver: npt.NDArray[np.uint32],
        heading: npt.NDArray[np.uint8],
        source_nodes: npt.NDArray[np.uint32],
        clip_ids: npt.NDArray[np.uint32],
        target: npt.NDArray[np.uint32],
        output: Literal["audio", "audio_target", "waveform"] = "audio",
    ) -> npt.NDArray[np.float32]: ...
    def rir(
        self, scene: int, source_node: int, receiver_node: int, heading: int
    ) -> npt.NDArray[np.float32]: ...
    def cache_stats(self) -> dict[str, int]: ...
