"""Analysis of a recorded run: signals and metrics of a bag, plots, report."""
