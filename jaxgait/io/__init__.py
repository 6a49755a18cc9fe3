"""Host-side input/output (numpy + h5py): BVH files and the HDF5 gait database."""

from .bvh import LENGTH_UNITS as LENGTH_UNITS
from .bvh import read_bvh as read_bvh
from .bvh import write_bvh as write_bvh
