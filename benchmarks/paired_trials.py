"""An old command name: it only says where the command went."""

raise SystemExit("benchmarks.paired_trials moved: use `python -m benchmarks.compare trials A B`")
