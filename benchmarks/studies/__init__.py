"""Studies a user may run to check the env beyond the test suite.

python -m benchmarks.studies.soak    # random and out-of-range actions, all cores
"""
