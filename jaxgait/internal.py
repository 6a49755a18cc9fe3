"""Semi-private names: what tests, notebooks and research code may use beyond ``jaxgait.X``.

As ``equinox.internal``: stable enough to import (``from jaxgait.internal import ...``) instead
of reaching into ``jaxgait._module`` files, but not part of the documented user API and free to
change between minor versions (the CHANGELOG says when).
"""

from __future__ import annotations

from . import _linalg
from . import _progress as _progress_module  # noqa: F401  (tests patch its progress_bar)
from ._progress import progress_bar as progress_bar
from .data import _synthetic as _synthetic_module
from .data._prepare import contact_path_ratio as contact_path_ratio
from .data._prepare import convert_take as convert_take
from .data._prepare import fit_reference_frames as fit_reference_frames
from .data._prepare import heading_per_stride as heading_per_stride
from .data._prepare import prepared_matrices as prepared_matrices
from .data._prepare import select_take_joints as select_take_joints
from .data._steps import walk_span as walk_span
from .data._takes import TrainingTake as TrainingTake
from .data._takes import as_training_takes as as_training_takes
from .data._takes import convert_takes as convert_takes
from .hsmm import _forward_backward as _forward_backward_module
from .hsmm._mlpg import mlpg_walks as mlpg_walks
from .hsmm._mlpg import trajectory_log_density as trajectory_log_density
from .io import _atomic as _atomic_module
from .io._atomic import atomic_path as atomic_path
from .io._atomic import remove_stale_temporaries as remove_stale_temporaries
from .motion._kinematics import end_site_positions as end_site_positions
from .motion._kinematics import world_transforms as world_transforms
from .motion._rig import aligned_frames as aligned_frames
from .motion._rig import change_frames as change_frames
from .motion._rig import local_matrices as local_matrices
from .motion._rig import mean_rotations as mean_rotations
from .motion._rig import nearest_rotations as nearest_rotations
from .motion._rig import principal_expmaps as principal_expmaps
from .motion._rig import to_source as to_source
from .motion._root import boundary_responsibilities as boundary_responsibilities
from .motion._root import foot_joint_heights as foot_joint_heights
from .motion._root import foot_points as foot_points
from .motion._root import stance_from_boundaries as stance_from_boundaries
from .motion._rotations import EULER_ORDERS as EULER_ORDERS
from .motion._rotations import quaternion_multiply as quaternion_multiply
from .synthesis import _batch as _batch_module
from .synthesis._batch import batch_frames as batch_frames
from .synthesis._contacts import band_of_normal_equations as band_of_normal_equations
from .synthesis._contacts import contact_residuals as contact_residuals
from .synthesis._contacts import enforce_contacts as enforce_contacts
from .synthesis._contacts import foot_chain_dims as foot_chain_dims
from .synthesis._contacts import solve_block_banded as solve_block_banded
from .synthesis._profile import step_speeds as step_speeds
from .synthesis._profile import walk_model as walk_model
from .synthesis._synthesis import escalate_contact_weight as escalate_contact_weight
from .synthesis._synthesis import frame_gaussians as frame_gaussians
from .synthesis._synthesis import model_walk_labels as model_walk_labels
from .synthesis._synthesis import walk_stance as walk_stance
from .training import _adaptation as _adaptation_module  # noqa: F401  (tests patch it)
from .training import _em as _em_module  # noqa: F401  (tests patch what it reads)
from .training import _transforms as _transforms_module  # noqa: F401  (tests read it)
from .training._adaptation import adapt_group as adapt_group
from .training._adaptation import to_training_takes as to_training_takes
from .training._em import global_variance_floor as global_variance_floor
from .training._em import initial_model as initial_model
from .training._em import max_duration_for as max_duration_for
from .training._em import maximise as maximise
from .training._em import maximise_reporting as maximise_reporting
from .training._em import model_log_likelihood as model_log_likelihood
from .training._em import observation_update as observation_update
from .training._em import stride_scale_of as stride_scale_of
from .training._em import take_features_np as take_features_np
from .training._em import update_durations as update_durations
from .training._solvers import converged as converged
from .training._solvers import newton_polish as newton_polish
from .training._solvers import polish_and_judge as polish_and_judge
from .training._statistics import GaitStatistics as GaitStatistics
from .training._statistics import gait_statistics as gait_statistics
from .training._statistics import make_batch as make_batch
from .training._transforms import cmllr_statistics as cmllr_statistics
from .training._transforms import fit_cmllr as fit_cmllr
from .training._transforms import fit_duration_transform as fit_duration_transform
from .training._transforms import fit_mllr_mean as fit_mllr_mean
from .training._transforms import identity_transform as identity_transform
from .training._transforms import map_update as map_update

# helpers that are private in their modules, under plain names
batch_core = _batch_module._batch_core
block_sums = _forward_backward_module._block_sums
cumsum_frames = _forward_backward_module._cumsum_frames
heel = _synthetic_module._heel
host_tag = _atomic_module._host_tag
temporary_pattern = _atomic_module._temporary_pattern
pid_alive = _atomic_module._pid_alive
seed_from_key = _synthetic_module._seed_from_key
subject_from_seed = _synthetic_module._subject_from_seed
synthetic_take_with_attrs = _synthetic_module._synthetic_take_with_attrs
window = _forward_backward_module._window
linalg = _linalg  # small dense linear algebra without LAPACK calls (see its docstring)

__all__ = sorted(n for n in dir() if not n.startswith("_") and n != "annotations")


# jaxgait.render needs matplotlib (the render extra): its names load when first asked for
# (``from jaxgait.internal import write_gif``) and are not in __all__.
_RENDER = {
    "CENTRE_COLOR": ("jaxgait.render._stick", "CENTRE_COLOR"),
    "LEFT_COLOR": ("jaxgait.render._stick", "LEFT_COLOR"),
    "MARGINS": ("jaxgait.render._stick", "_MARGINS"),
    "RIGHT_COLOR": ("jaxgait.render._stick", "RIGHT_COLOR"),
    "limb_side": ("jaxgait.render._stick", "limb_side"),
    "world_points": ("jaxgait.render._stick", "world_points"),
    "write_gif": ("jaxgait.render._animation", "write_gif"),
}


def __getattr__(name: str):
    if name in _RENDER:
        import importlib

        module, attr = _RENDER[name]
        return getattr(importlib.import_module(module), attr)
    raise AttributeError(f"module 'jaxgait.internal' has no attribute {name!r}")
