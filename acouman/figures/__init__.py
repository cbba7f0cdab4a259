"""Figures: field slices and benchmark plots, run logs as tracking plots and animations."""
