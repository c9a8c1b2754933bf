"""An old command name: it only says where the command went."""

raise SystemExit("benchmarks/vector_speed.py moved: use `python -m benchmarks.speed.vector_speed`")
