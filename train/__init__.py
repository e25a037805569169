"""Thin command-line layer: calibration, recording, training, evaluation, comparison, demo, bench."""
