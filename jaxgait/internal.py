"""Semi-private names: what tests, notebooks and research code may use beyond ``jaxgait.X``.

As ``equinox.internal``: stable enough to import (``from jaxgait.internal import ...``) instead
of reaching into ``jaxgait._module`` files, but not part of the documented user API and free to
change between minor versions (the CHANGELOG says when).
"""

from __future__ import annotations

from . import _linalg
from ._adaptation import cmllr_statistics as cmllr_statistics
from ._adaptation import fit_cmllr as fit_cmllr
from ._adaptation import fit_duration_transform as fit_duration_transform
from ._adaptation import map_update as map_update
from ._batch import batch_frames as batch_frames
from ._em import GaitStatistics as GaitStatistics
from ._em import TrainingTake as TrainingTake
from ._em import converged as converged
from ._em import convert_takes as convert_takes
from ._em import gait_statistics as gait_statistics
from ._em import initial_model as initial_model
from ._em import make_batch as make_batch
from ._em import max_duration_for as max_duration_for
from ._em import maximise as maximise
from ._em import stride_scale_of as stride_scale_of
from ._em import update_durations as update_durations
from ._mlpg import trajectory_log_density as trajectory_log_density
from ._prepare import contact_path_ratio as contact_path_ratio
from ._prepare import convert_take as convert_take
from ._prepare import fit_reference_frames as fit_reference_frames
from ._prepare import heading_per_stride as heading_per_stride
from ._prepare import prepared_matrices as prepared_matrices
from ._prepare import select_take_joints as select_take_joints
from ._profile import step_speeds as step_speeds
from ._profile import walk_model as walk_model
from ._progress import progress_bar as progress_bar
from ._rig import aligned_frames as aligned_frames
from ._rig import change_frames as change_frames
from ._rig import local_matrices as local_matrices
from ._rig import mean_rotations as mean_rotations
from ._rig import nearest_rotations as nearest_rotations
from ._rig import principal_expmaps as principal_expmaps
from ._rig import to_source as to_source
from ._steps import walk_span as walk_span
from ._synthesis import model_walk_labels as model_walk_labels

linalg = _linalg  # small dense linear algebra without LAPACK calls (see its docstring)

__all__ = sorted(n for n in dir() if not n.startswith("_") and n != "annotations")
