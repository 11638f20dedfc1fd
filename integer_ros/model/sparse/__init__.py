"""Sparse voxel tensors, kernel maps and sparse 3-D convolutions in plain PyTorch."""
