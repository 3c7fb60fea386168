"""The report's heuristic baselines as agents, so one evaluation path serves every row of the
table. Both read the privileged `on_target` flag (ground truth: "perfect stopping")."""

from __future__ import annotations

import numpy as np

from savn.envs import ACTIONS

STOP, FORWARD = ACTIONS.index("stop"), ACTIONS.index("move_forward")


class PerfectStopBaseline:
    learned = False
    privileged = True
    name = "baseline"

    def __init__(self, seed: int = 0):
        self.rng = np.random.default_rng(seed)

    def moves(self, n: int) -> np.ndarray:
        raise NotImplementedError

    def act_numpy(self, info: dict) -> np.ndarray:
        on = np.asarray(info["on_target"], dtype=bool)
        return np.where(on, STOP, self.moves(len(on))).astype(np.int64)


class RandomPerfectStop(PerfectStopBaseline):
    """A uniformly random action of {MoveForward, TurnLeft, TurnRight}; Stop on the target."""

    name = "random-perfect-stop"

    def moves(self, n):
        return self.rng.integers(1, len(ACTIONS), size=n)


class ForwardPerfectStop(PerfectStopBaseline):
    """Always MoveForward; Stop on the target."""

    name = "forward-perfect-stop"

    def moves(self, n):
        return np.full(n, FORWARD)
