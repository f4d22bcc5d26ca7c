"""Closed-loop simulation without a bus, and the paper's experiments with their figures."""
