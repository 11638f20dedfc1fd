"""The student network (FCGF ResUNet) and its self-describing checkpoints."""
