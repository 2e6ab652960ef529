"""vinelpr: LiDAR place recognition for vineyards and other repetitive outdoor sites."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vinelpr")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
