"""The timing of a shift: the env's control step and the phases' durations.

One definition for the simulator, the env, the compiled step and the OCP's default grid.
"""

from __future__ import annotations

from dataclasses import dataclass

from .phases import PHASES, Phase

DT = 0.004  # s, the env's control step (and the OCP's default interval)


@dataclass(frozen=True, slots=True, kw_only=True)
class Schedule:
    """Phase timing of a shift (the paper's Sec. 4: fixed phase durations for the jerk problems,
    free ones for the minimum-time problem; docs/model.md, "Phases and timing")."""

    mode: str = "fixed"  # "fixed" (jerk problems) or "event" (minimum-time problem)
    durations: tuple[float, float, float, float] = (0.7, 0.3, 0.2, 0.4)  # s, fixed mode
    min_durations: tuple[float, float, float, float] = (0.2, 0.3, 0.05, 0.05)  # s, event mode
    t_max: float = 4.0  # s, time limit of an event-mode shift

    def __post_init__(self) -> None:
        if self.mode not in ("fixed", "event"):
            raise ValueError(f"invalid schedule mode = {self.mode!r}: 'fixed' or 'event'")
        for name in ("durations", "min_durations"):
            values = getattr(self, name)
            if len(values) != 4 or not all(isinstance(v, int | float) and v > 0 for v in values):
                raise ValueError(f"invalid schedule {name} = {values!r}: four durations > 0")
        if not self.t_max > sum(self.min_durations):
            raise ValueError(f"invalid schedule t_max = {self.t_max!r}: below the minimums")

    @property
    def total(self) -> float:
        """Nominal shift duration (fixed mode) [s]."""
        return float(sum(self.durations))

    def fixed_duration(self, phase: Phase) -> float | None:
        """Duration a phase must last, or None if it ends on its conditions (event mode)."""
        if self.mode == "fixed" or not PHASES[phase].free_duration:
            return self.durations[phase] if self.mode == "fixed" else self.min_durations[phase]
        return None
