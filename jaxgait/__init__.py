"""jaxgait: statistical human-gait synthesis with trajectory hidden semi-Markov models in JAX.

Implements Tilmanne & Dutoit, "Walker Speed Adaptation in Gait Synthesis": motion capture ->
exponential-map features with deltas -> step segmentation -> an average HSMM gait model ->
per subject x speed adapted models -> interpolation / extrapolation of speed -> MLPG synthesis
of walks with the root trajectory rebuilt from foot contacts.

The public API is what this module re-exports, by stage of the data flow:

- motion and rotations: ``Motion``, ``Skeleton``, rotation conversions, ``forward_kinematics``;
- data: ``read_bvh``/``write_bvh``, ``normalize_heading``, ``detect_steps``, ``GaitDatabase``,
  ``build_database``; the embedded synthetic walker: ``synthetic_database``, ``synthetic_take``;
- numerical core: ``delta_features``, ``LeftRightHSMM``, ``hsmm_posterior``,
  ``hsmm_log_likelihood``, ``hsmm_viterbi``, ``duration_log_pmf``, ``mlpg``;
- training and adaptation: ``GaitModel``, ``train_average_model``, ``adapt``, ``adapt_all``,
  ``train_gait_models``, ``save_model``/``load_model``, checkpoints;
- synthesis and control: ``interpolate``, ``mix``, ``synthesize``, ``walking_speed``,
  ``fit_interp_to_speed``, ``estimate_interp``, ``estimate_mix``, ``synthesize_batch``,
  joint limits.

Pictures and animations live in the optional :mod:`jaxgait.render` (matplotlib), the command
line in :mod:`jaxgait.cli`.

The names are loaded lazily (PEP 562): ``import jaxgait`` imports neither JAX nor h5py, so the
command line starts fast; the first use of a name imports its module. Type checkers and the
documentation read the imports in the ``TYPE_CHECKING`` block below, which is also the one list
the lazy loader reads.
"""

from __future__ import annotations

import ast as _ast
import importlib as _importlib
from pathlib import Path as _Path
from typing import TYPE_CHECKING

from . import errors as errors
from ._version import __version__ as __version__
from ._xla_flags import apply_xla_workarounds as _apply_xla_workarounds

_apply_xla_workarounds()

if TYPE_CHECKING:
    from .data._prepare import JointMapping as JointMapping
    from .data._prepare import common_joint_set as common_joint_set
    from .data._steps import STEP_MODELS as STEP_MODELS
    from .data._steps import StepSegmentation as StepSegmentation
    from .data._steps import detect_steps as detect_steps
    from .data._steps import foot_contacts as foot_contacts
    from .data._steps import heel_strikes as heel_strikes
    from .data._synthetic import JOINT_RANGES as JOINT_RANGES
    from .data._synthetic import SYNTHETIC_JOINTS as SYNTHETIC_JOINTS
    from .data._synthetic import SYNTHETIC_STYLES as SYNTHETIC_STYLES
    from .data._synthetic import SyntheticSubject as SyntheticSubject
    from .data._synthetic import synthetic_database as synthetic_database
    from .data._synthetic import synthetic_skeleton as synthetic_skeleton
    from .data._synthetic import synthetic_subject as synthetic_subject
    from .data._synthetic import synthetic_take as synthetic_take
    from .data._validation import validate_training_takes as validate_training_takes
    from .errors import BVHError as BVHError
    from .errors import ConfigurationError as ConfigurationError
    from .errors import DatabaseError as DatabaseError
    from .errors import JaxgaitError as JaxgaitError
    from .errors import ModelFileError as ModelFileError
    from .errors import SchemaVersionError as SchemaVersionError
    from .errors import ShapeError as ShapeError
    from .errors import TrainingDataError as TrainingDataError
    from .hsmm._duration import duration_log_pmf as duration_log_pmf
    from .hsmm._features import delta_features as delta_features
    from .hsmm._features import window_valid_mask as window_valid_mask
    from .hsmm._forward_backward import HSMMPosterior as HSMMPosterior
    from .hsmm._forward_backward import ViterbiPath as ViterbiPath
    from .hsmm._forward_backward import hsmm_log_likelihood as hsmm_log_likelihood
    from .hsmm._forward_backward import hsmm_posterior as hsmm_posterior
    from .hsmm._forward_backward import hsmm_viterbi as hsmm_viterbi
    from .hsmm._forward_backward import observation_log_likelihood as observation_log_likelihood
    from .hsmm._hsmm import LeftRightHSMM as LeftRightHSMM
    from .hsmm._hsmm import concatenate as concatenate
    from .hsmm._mlpg import mlpg as mlpg
    from .io.bvh import read_bvh as read_bvh
    from .io.bvh import write_bvh as write_bvh
    from .io.checkpoint import Checkpoint as Checkpoint
    from .io.checkpoint import load_checkpoint as load_checkpoint
    from .io.checkpoint import save_checkpoint as save_checkpoint
    from .io.database import BuildReport as BuildReport
    from .io.database import GaitDatabase as GaitDatabase
    from .io.database import Take as Take
    from .io.database import TakeKey as TakeKey
    from .io.database import build_database as build_database
    from .io.model_file import load_model as load_model
    from .io.model_file import load_model_metadata as load_model_metadata
    from .io.model_file import save_model as save_model
    from .model._model import HTS_WINDOWS as HTS_WINDOWS
    from .model._model import GaitModel as GaitModel
    from .motion._feet import find_feet as find_feet
    from .motion._feet import foot_joints as foot_joints
    from .motion._feet import locomotion_joints as locomotion_joints
    from .motion._feet import side_of as side_of
    from .motion._kinematics import forward_kinematics as forward_kinematics
    from .motion._motion import Motion as Motion
    from .motion._motion import Skeleton as Skeleton
    from .motion._motion import normalize_heading as normalize_heading
    from .motion._root import from_treadmill as from_treadmill
    from .motion._root import is_treadmill_walk as is_treadmill_walk
    from .motion._root import root_trajectory as root_trajectory
    from .motion._root import stance_foot_slip as stance_foot_slip
    from .motion._root import treadmill_belt as treadmill_belt
    from .motion._rotations import euler_to_matrix as euler_to_matrix
    from .motion._rotations import expmap_to_matrix as expmap_to_matrix
    from .motion._rotations import expmap_to_quaternion as expmap_to_quaternion
    from .motion._rotations import make_expmap_continuous as make_expmap_continuous
    from .motion._rotations import matrix_to_euler as matrix_to_euler
    from .motion._rotations import matrix_to_expmap as matrix_to_expmap
    from .motion._rotations import matrix_to_quaternion as matrix_to_quaternion
    from .motion._rotations import quaternion_to_expmap as quaternion_to_expmap
    from .motion._rotations import quaternion_to_matrix as quaternion_to_matrix
    from .synthesis._batch import synthesize_batch as synthesize_batch
    from .synthesis._control import SpeedFit as SpeedFit
    from .synthesis._control import estimate_interp as estimate_interp
    from .synthesis._control import estimate_mix as estimate_mix
    from .synthesis._control import fit_interp_to_speed as fit_interp_to_speed
    from .synthesis._control import relaxed_speed as relaxed_speed
    from .synthesis._control import step_duration_statistics as step_duration_statistics
    from .synthesis._control import step_durations as step_durations
    from .synthesis._control import walking_speed as walking_speed
    from .synthesis._interpolation import interpolate as interpolate
    from .synthesis._interpolation import mix as mix
    from .synthesis._limits import JointLimits as JointLimits
    from .synthesis._limits import apply_joint_limits as apply_joint_limits
    from .synthesis._limits import count_limit_violations as count_limit_violations
    from .synthesis._limits import learn_joint_limits as learn_joint_limits
    from .synthesis._profile import SpeedProfileFit as SpeedProfileFit
    from .synthesis._profile import estimate_interp_profile as estimate_interp_profile
    from .synthesis._profile import fit_speed_profile as fit_speed_profile
    from .synthesis._profile import profile_frames as profile_frames
    from .synthesis._profile import profile_speeds as profile_speeds
    from .synthesis._profile import synthesize_profile as synthesize_profile
    from .synthesis._synthesis import SynthesisArrays as SynthesisArrays
    from .synthesis._synthesis import SynthesizedWalk as SynthesizedWalk
    from .synthesis._synthesis import duration_pmf_mean as duration_pmf_mean
    from .synthesis._synthesis import integer_durations as integer_durations
    from .synthesis._synthesis import measure_slip as measure_slip
    from .synthesis._synthesis import state_durations as state_durations
    from .synthesis._synthesis import synthesize as synthesize
    from .synthesis._synthesis import synthesize_arrays as synthesize_arrays
    from .synthesis._synthesis import walk_labels as walk_labels
    from .training._adaptation import AdaptationConfig as AdaptationConfig
    from .training._adaptation import AdaptationDetails as AdaptationDetails
    from .training._adaptation import adapt as adapt
    from .training._adaptation import adapt_all as adapt_all
    from .training._adaptation import adapt_all_details as adapt_all_details
    from .training._adaptation import select_model as select_model
    from .training._em import EMProgress as EMProgress
    from .training._em import fit_average_model as fit_average_model
    from .training._em import train_average_model as train_average_model
    from .training._pipeline import train_gait_models as train_gait_models
    from .training._sat import adaptive_training as adaptive_training
    from .training._statistics import take_features as take_features
    from .training._transforms import GaitTransform as GaitTransform
    from .training._transforms import apply_transform as apply_transform


def _exports() -> dict[str, str]:
    """``{public name: module}`` from the ``TYPE_CHECKING`` imports of this file."""
    tree = _ast.parse(_Path(__file__).read_text(encoding="utf-8"))
    block = next(n for n in tree.body if isinstance(n, _ast.If)
                 and getattr(n.test, "id", None) == "TYPE_CHECKING")
    return {a.asname or a.name: "." * n.level + (n.module or "")
            for n in block.body if isinstance(n, _ast.ImportFrom) for a in n.names}


_EXPORTS = _exports()
__all__ = sorted([*_EXPORTS, "errors", "__version__"])


_SUBMODULES = ("internal", "io", "render", "cli")  # loaded on first attribute access
_DEPRECATED = {"synthesize_walk": "synthesize"}  # 0.2: synthesize returns the SynthesizedWalk


def __getattr__(name: str):
    if name in _DEPRECATED:
        import warnings

        warnings.warn(f"jaxgait.{name} is deprecated: use jaxgait.{_DEPRECATED[name]}, which "
                      "returns the same SynthesizedWalk", DeprecationWarning, stacklevel=2)
        return __getattr__(_DEPRECATED[name])
    if name in _SUBMODULES:
        return _importlib.import_module(f".{name}", __name__)
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'jaxgait' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module, __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
