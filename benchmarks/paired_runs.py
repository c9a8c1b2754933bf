"""An old command name: it only says where the command went."""

raise SystemExit("benchmarks.paired_runs moved: use `python -m benchmarks.compare runs A B`")
