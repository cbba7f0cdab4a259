"""Experiments on the loop: task set-up, run drivers, summaries, benchmarks, identification
sweeps and run folders; what the command line calls."""
