"""landsite: find a safe landing site for a drone in a dense city.

A multi-resolution probabilistic descent (Beta beliefs per 2 m cell, a prior from an outdated
labelled map, a segmentation network as sensor, Beta-Binomial or GBD updates across altitudes).
See ``docs/conventions.md`` for frames, units and index order.
"""

__version__ = "0.1.0"
