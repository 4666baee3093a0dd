"""The paper's experiments (and more): metrics.json and plots."""
