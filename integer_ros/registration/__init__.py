"""The registration engine: preprocessing, features, matching, SC2-PCR, checks, odometry."""
