"""Speed benchmarks: each times the project's code against a baseline measured in the same run.

python -m benchmarks.speed.env_speed       # env step vs its physics and cloud floors
python -m benchmarks.speed.vector_speed    # vector envs vs one env
python -m benchmarks.speed.policy_speed    # MoDex action chunk and training step
python -m benchmarks.speed.finetune_speed  # DPPO rollout / update, decision vs env time
python -m benchmarks.speed.collect_speed   # expert collection, 1 worker vs the pool
"""
