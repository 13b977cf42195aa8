"""Judging what the pipeline makes: distance metrics, maze ground truth, the true-distance reward,
policy evaluation, plots and figures. Imported by the CLI and the benchmarks, never by the pipeline."""
