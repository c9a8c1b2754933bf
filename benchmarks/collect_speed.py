"""An old command name: it only says where the command went."""

raise SystemExit(
    "benchmarks/collect_speed.py moved: use `python -m benchmarks.speed.collect_speed`"
)
