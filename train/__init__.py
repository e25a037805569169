"""Thin command-line layer: calibrate, record, train, evaluate, compare, demo, bench."""
