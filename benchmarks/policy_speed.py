"""An old command name: it only says where the command went."""

raise SystemExit("benchmarks/policy_speed.py moved: use `python -m benchmarks.speed.policy_speed`")
