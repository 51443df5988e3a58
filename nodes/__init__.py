"""Component processes: one module per node, each run with `python -m plem_runtime.nodes.<name>`."""
