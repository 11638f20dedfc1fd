"""Scoring: the paper's metrics and pairs, pose-free agreement checks, soak verdicts."""
