"""The `elast` command: wires envs, training and the elast_ompl planner together."""
