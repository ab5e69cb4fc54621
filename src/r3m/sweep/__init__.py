"""Sweeps over control configs: YAML grids, local or Ray engines, the paper's selection
rule and table."""
