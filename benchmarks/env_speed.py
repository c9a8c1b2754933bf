"""An old command name: it only says where the command went."""

raise SystemExit("benchmarks/env_speed.py moved: use `python -m benchmarks.speed.env_speed`")
