"""Reproducible experiments: the paper's simulation and comparisons of the learning laws."""
