"""An old command name: it only says where the command went."""

raise SystemExit("benchmarks/soak.py moved: use `python -m benchmarks.studies.soak`")
