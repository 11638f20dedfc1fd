"""Sparse voxel tensors, kernel maps and sparse 3-D convolutions: PyTorch, with the maps
built in compiled code (numba) on the CPU."""
