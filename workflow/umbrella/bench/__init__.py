"""What accuracy costs in time: benchmark studies, their problems, timing and report.
The top layer: imports any layer below, nothing imports it."""
