"""An old command name: it only says where the command went."""

raise SystemExit(
    "benchmarks/finetune_speed.py moved: use `python -m benchmarks.speed.finetune_speed`"
)
