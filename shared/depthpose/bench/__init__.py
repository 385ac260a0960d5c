"""Evaluation suite and benchmarks in the form of the paper's Sect. 4 (Baak et al. 2011).

:mod:`~depthpose.bench.suite` defines the fixed suite of simulated sequences,
:mod:`~depthpose.bench.metrics` the accuracy measures, :mod:`~depthpose.bench.accuracy`
and :mod:`~depthpose.bench.speed` run the two benchmarks, :mod:`~depthpose.bench.plots`
draws their figures.  The commands are ``depthpose bench accuracy`` and
``depthpose bench speed``.
"""
