"""The application: a mission assembled, flown, judged and written, as library calls.

* :func:`fly_mission` (:mod:`~landsite.app.fly`) -- the main job as one call (``landsite fly``);
* :mod:`~landsite.app.parts` -- the sensor and the simulator a mission is made of, by name;
* :mod:`~landsite.app.strategies` -- the strategies a mission can fly (the evaluation compares them);
* :mod:`~landsite.app.omniscient` -- the floor, which knows the truth;
* :mod:`~landsite.app.verdict` -- the evaluator's verdicts: truth at the touchdown and on the
  declared site, asked after the mission ended.

It sits above the mission, the simulators and the reports, and below the experiments and the CLI,
which call it. Mission and sensing code never import it (the truth reaches the mission's record
only through :mod:`~landsite.app.verdict`, after the flight).
"""

from landsite.app.fly import fly_mission

__all__ = ["fly_mission"]
