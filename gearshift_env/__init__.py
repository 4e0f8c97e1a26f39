"""gearshift: engine-controlled gearshifts of a diesel-electric truck with driveline backlash.

Importing the package registers the Gymnasium environments:

* ``Gearshift-v0``: the paper's jerk + fuel problem on its fixed phase schedule;
* ``GearshiftMinTime-v0``: the minimum-time problem (event-driven phase ends);
* ``GearshiftRandom-v0``: ``Gearshift-v0`` with domain randomisation of mass, grade, backlash
  size and start speed, seeded from ``reset(seed=...)``;
* ``GearshiftDown-v0``: a down-shift under traction (``family="downshift"``);
* ``GearshiftCoasting-v0``: an up-shift while coasting downhill (``family="coasting-upshift"``).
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

register(
    id="GearshiftDown-v0",
    entry_point="gearshift_env.env:GearshiftEnv",
    vector_entry_point=_VECTOR,
    kwargs={"family": "downshift"},
)
register(
    id="GearshiftCoasting-v0",
    entry_point="gearshift_env.env:GearshiftEnv",
    vector_entry_point=_VECTOR,
    kwargs={"family": "coasting-upshift"},
)

__all__ = ["__version__"]
