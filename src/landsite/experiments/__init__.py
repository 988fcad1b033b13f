"""Experiments and evaluation: what is judged against the truth after (or beside) a mission.

``evaluate`` gives a mission its verdict (truth at the true touchdown footprint). Mission code never
imports this package; the CLI, the benchmarks and the tests do.
"""
