"""Evaluation of any registered policy on the paper's protocol, one job per module (in the shape
of Diffusion Policy's ``env_runner/``: a runner built with its config and envs, whose
``run(policy_factory)`` returns rows and metrics):

- :mod:`~modex_policies.evaluation.protocol`: :class:`EvalConfig`, :class:`TrialSpec`, the
  episode seeds, the trial specs and their start-state histories;
- :mod:`~modex_policies.evaluation.trial`: one trial and its ``episodes.csv`` row;
- :mod:`~modex_policies.evaluation.runners`: :class:`EvalRunner` and the pool and Ray backends,
  :mod:`~modex_policies.evaluation.vector` the vector backend,
  :mod:`~modex_policies.evaluation.sequences` the full-sequence runner;
- :mod:`~modex_policies.evaluation.stats`: the Wilson interval, paired differences, summaries;
- :mod:`~modex_policies.evaluation.results`: the one reader and writer of ``episodes.csv``,
  ``metrics.json``, ``provenance.json`` (and of training logs, through ``csvlog.read_log``);
- :mod:`~modex_policies.evaluation.report`: ``summary.md`` / ``summary.csv``;
- :mod:`~modex_policies.evaluation.cache`: the row cache, keyed by the code the runners import;
- :mod:`~modex_policies.evaluation.cli`: ``python -m modex_policies.evaluate``.

This package module imports none of them, so importing one module (the cache digest walks the
runners' imports) pulls in only what that module needs.
"""
