"""Paired comparisons of evaluations and fine-tuning runs: ``python -m benchmarks.compare
trials|runs|rollouts|log-vs-rollouts`` (:mod:`benchmarks.compare.cli`), their statistics from
:mod:`modex_policies.evaluation.stats`, their files read through
:mod:`modex_policies.evaluation.results`."""
