"""Analysis of logged runs: fits, reports, plots, exports, experiments."""
