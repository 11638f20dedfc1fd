"""Data in and out: the Cloud type, PointCloud2, cloud files, KITTI folders, MCAP bags, results folders."""
