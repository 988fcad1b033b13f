"""Experiments and evaluation: what is judged against the truth after (or beside) a mission.

* :func:`fly_mission` -- the main job as one library call (``landsite fly``);
* :mod:`~landsite.experiments.evaluate` -- the verdicts: truth at the touchdown and on the declared site;
* :mod:`~landsite.experiments.strategies` -- the strategies the evaluation compares;
* :mod:`~landsite.experiments.omniscient` -- the floor, which knows the truth;
* :mod:`~landsite.experiments.montecarlo` -- every strategy on the same seeds, on Dask
  (``landsite evaluate``), with :mod:`~landsite.experiments.summary` and
  :mod:`~landsite.experiments.stats`;
* :mod:`~landsite.experiments.paper` -- the paper's figure 14 and figures 10-11
  (``landsite experiment altitude-trials | single-altitude``);
* :mod:`~landsite.experiments.robustness` -- the evaluation under degraded prior maps, navigation
  and crowds (``landsite experiment robustness``).

Mission code never imports this package; the CLI, the benchmarks and the tests do.
"""

from landsite.experiments.missions import fly_mission

__all__ = ["fly_mission"]
