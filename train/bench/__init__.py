"""The benchmarks behind the project's targets, each printing its figures, its PASS / FAIL
checks and the command that reproduces it (``active-caster bench TARGET``):

* :mod:`train.bench.estimators`: accuracy against the Cramer-Rao bound, NEES and cost of every
  estimator;
* :mod:`train.bench.env`: ``ActiveCaster-v0`` steps/s next to LunarLander-v3;
* :mod:`train.bench.control`: resolved-rate control with true, estimated and nominal positions;
* :mod:`train.bench.policies`: the shipped RL policies against resolved-rate control.

Their JSON output is what ``docs/benchmarks.md`` is written from (:mod:`train.bench.docs`).
"""
