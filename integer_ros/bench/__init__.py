"""`integer-ros bench`: benchmarks that print figures and write JSON (sections: cli.py)."""
