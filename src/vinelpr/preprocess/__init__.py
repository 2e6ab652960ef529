"""Cloud preprocessing: cleaning, voxel grids, backbone normalisation, on-disk cache."""

from vinelpr.preprocess.clean import CleanReport, EmptyCloudError, clean_cloud, horizontal_range
from vinelpr.preprocess.voxel import VoxelGroups, group_by_voxel, voxel_downsample, voxel_indices

__all__ = [
    "CleanReport",
    "EmptyCloudError",
    "VoxelGroups",
    "clean_cloud",
    "group_by_voxel",
    "horizontal_range",
    "voxel_downsample",
    "voxel_indices",
]
