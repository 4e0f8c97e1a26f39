"""gearshift: engine-controlled up-shift of a diesel-electric truck with driveline backlash.

Importing the package registers the Gymnasium environments:

* ``Gearshift-v0``: the paper's jerk + fuel problem on its fixed phase schedule;
* ``GearshiftMinTime-v0``: the minimum-time problem (event-driven phase ends);
* ``GearshiftRandom-v0``: ``Gearshift-v0`` with domain randomisation of mass, grade, backlash
  size and start speed, seeded from ``reset(seed=...)``.
"""

from gymnasium.envs.registration import register

__version__ = "0.1.0"

_VECTOR = "gearshift_env.vector:GearshiftVectorEnv"
register(
    id="Gearshift-v0", entry_point="gearshift_env.env:GearshiftEnv", vector_entry_point=_VECTOR
)
register(
    id="GearshiftMinTime-v0",
    entry_point="gearshift_env.env:GearshiftEnv",
    kwargs={"timing": "event"},
)
register(
    id="GearshiftRandom-v0",
    entry_point="gearshift_env.env:GearshiftEnv",
    vector_entry_point=_VECTOR,
    kwargs={"randomize": True},
)

__all__ = ["__version__"]
