"""What the engine flies and what a flight records: plans, their commands in the truth, open-loop playback.

A :class:`Plan` holds its controls on its own grid (zero-order hold); :func:`fly` sends
them to the truth segment by segment (the throttle optionally sent ahead of the plan,
for the guidance's engine model) until the plan's window ends or the path reaches the pad.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from flipnlp.studies.closed_loop.truth import Truth

EPS_S = 1e-9  # time comparisons [s]


@dataclass
class Plan:
    """A plan from ``start_s`` over ``duration_s`` on K equal intervals (states and controls non-dimensional)."""

    start_s: float
    duration_s: float
    states: np.ndarray
    controls: np.ndarray
    multipliers: dict | None = None
    free_time: bool = False  # solved with a free landing time

    @property
    def end_s(self) -> float:
        """The plan's landing time [s]."""
        return self.start_s + self.duration_s

    @property
    def node_times_s(self) -> np.ndarray:
        return self.start_s + self.duration_s * np.linspace(0.0, 1.0, self.controls.shape[1] + 1)

    def command(self, t_s) -> np.ndarray:
        """The plan's controls held at time(s) ``t_s`` [s]: (2,) or (2, n), throttle [-] and gimbal [rad]."""
        K = self.controls.shape[1]
        index = np.clip(np.floor((np.asarray(t_s) - self.start_s) / self.duration_s * K + 1e-9), 0, K - 1)
        return self.controls[:, index.astype(int)]

    def sent(self, t_s: float, lead_s: float = 0.0) -> np.ndarray:
        """The command sent at ``t_s`` [s]: the gimbal's, and the throttle planned ``lead_s`` [s] later (2,)."""
        command = self.command(t_s)
        if lead_s:
            command = np.array([self.command(t_s + lead_s)[0], command[1]])
        return command

    def switch_times(self, t0_s: float, t1_s: float, lead_s: float = 0.0) -> np.ndarray:
        """The switches of :meth:`sent` inside ``(t0, t1)`` [s]."""
        t = self.node_times_s
        t = np.unique(np.concatenate([t, t - lead_s])) if lead_s else t
        return t[(t > t0_s + EPS_S) & (t < t1_s - EPS_S)]

    def pieces(self, t0_s: float, t1_s: float, time_s: float, lead_s: float = 0.0) -> list:
        """The commands sent from ``t0`` to ``t1`` [s] as ``(dt, u)`` pieces, ``dt`` in units of ``time_s`` [s]."""
        cuts = np.unique(np.concatenate([[t0_s, t1_s], self.switch_times(t0_s, t1_s, lead_s)]))
        return [((b - a) / time_s, self.sent(0.5 * (a + b), lead_s)) for a, b in itertools.pairwise(cuts)]


@dataclass
class Flight:
    """What one method flew: segments (SI), states at their ends, re-solves, estimates, plans; the contact [s]."""

    method: str
    segments: dict = field(default_factory=dict)
    states: list = field(default_factory=list)
    resolves: list = field(default_factory=list)
    estimates: list = field(default_factory=list)
    plans: list = field(default_factory=list)
    contact_s: float | None = None  # when the path reached the pad's height: the flight ended there

    def start(self, truth: Truth) -> np.ndarray:
        """Record and return the truth's initial state."""
        z = truth.z0
        self.states.append(z[:8] * truth.problem.scales.state_si)
        return z


def fly(
    truth: Truth, flight: Flight, z: np.ndarray, t0_s: float, t1_s: float, plan: Plan, lead_s: float = 0.0, trim=None
):
    """Fly ``plan``'s commands from ``t0`` to ``t1`` [s] in the truth, appending segments; stop at contact.

    ``lead_s``: the throttle is sent that far [s] ahead of the plan (:meth:`Plan.sent`); ``trim``: a
    :class:`~flipnlp.studies.closed_loop.trim.GimbalTrim` whose offset each gimbal command sent is less. Returns the
    truth's state and the commands meant as ``(dt, u)`` pieces (non-dimensional, for the filters).
    """
    switches = plan.switch_times(t0_s, t1_s, lead_s)
    cuts = np.unique(np.concatenate([[t0_s, t1_s], switches, truth.gust_times(t0_s, t1_s)]))
    flown = []
    for a, b in itertools.pairwise(cuts):
        command = plan.sent(0.5 * (a + b), lead_s)
        segment = truth.segment(float(a), float(b), command if trim is None else trim.sent(command))
        z, segment["t_end_s"] = truth.fly(z, segment)
        for key, value in segment.items():
            flight.segments.setdefault(key, []).append(value)
        flight.states.append(z[:8] * truth.problem.scales.state_si)
        flown.append(((segment["t_end_s"] - a) / truth.problem.scales.time_s, command))
        if segment["t_end_s"] < b - EPS_S:
            flight.contact_s = segment["t_end_s"]
            break
    return z, flown


def fly_open_loop(truth: Truth, plan: Plan, final_time_s: float) -> Flight:
    """Play ``plan``'s controls back in the truth, no feedback."""
    flight = Flight("open_loop")
    fly(truth, flight, flight.start(truth), 0.0, final_time_s, plan)
    return flight
