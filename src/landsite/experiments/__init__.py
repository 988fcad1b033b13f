"""Experiments and evaluation: many missions judged against the truth, and the models fitted from them.

* :mod:`~landsite.experiments.montecarlo` -- every strategy on the same seeds, on Dask
  (``landsite evaluate``), with :mod:`~landsite.experiments.summary` and
  :mod:`~landsite.experiments.stats`;
* :mod:`~landsite.experiments.calibrate` -- the sensor model and the site model from calibration
  flights (``landsite calibrate``);
* :mod:`~landsite.experiments.paper` -- the paper's figure 14 and figures 10-11
  (``landsite experiment altitude-trials | single-altitude``);
* :mod:`~landsite.experiments.robustness` -- the evaluation under degraded prior maps, navigation
  and crowds (``landsite experiment robustness``).

Each flies its missions through :mod:`landsite.app`. Mission code never imports this package; the
CLI, the benchmarks and the tests do.
"""
