"""jaxgait: statistical human-gait synthesis with trajectory hidden semi-Markov models in JAX.

Implements Tilmanne & Dutoit, "Walker Speed Adaptation in Gait Synthesis": motion capture ->
exponential-map features with deltas -> step segmentation -> an average HSMM gait model ->
per subject x speed adapted models -> interpolation / extrapolation of speed -> MLPG synthesis
of walks with the root trajectory rebuilt from foot contacts.

The public API is what this module re-exports. Sections below follow the data flow; each is
owned by one module.
"""

from . import errors as errors
from .errors import (
    BVHError as BVHError,
    ConfigurationError as ConfigurationError,
    DatabaseError as DatabaseError,
    JaxgaitError as JaxgaitError,
    ModelFileError as ModelFileError,
    SchemaVersionError as SchemaVersionError,
    ShapeError as ShapeError,
    TrainingDataError as TrainingDataError,
)

# --- motion, rotations, kinematics ---------------------------------------------------------
from ._motion import Motion as Motion, Skeleton as Skeleton
from ._rotations import (
    euler_to_matrix as euler_to_matrix,
    expmap_to_matrix as expmap_to_matrix,
    expmap_to_quaternion as expmap_to_quaternion,
    make_expmap_continuous as make_expmap_continuous,
    matrix_to_euler as matrix_to_euler,
    matrix_to_expmap as matrix_to_expmap,
    matrix_to_quaternion as matrix_to_quaternion,
    quaternion_to_expmap as quaternion_to_expmap,
    quaternion_to_matrix as quaternion_to_matrix,
)
from ._kinematics import forward_kinematics as forward_kinematics

# --- data: BVH, steps, database (issue 3) --------------------------------------------------
from ._motion import normalize_heading as normalize_heading
from ._steps import (
    STEP_MODELS as STEP_MODELS,
    StepSegmentation as StepSegmentation,
    detect_steps as detect_steps,
    find_feet as find_feet,
    foot_contacts as foot_contacts,
    heel_strikes as heel_strikes,
)
from .io.bvh import read_bvh as read_bvh, write_bvh as write_bvh
from .io.database import (
    BuildReport as BuildReport,
    GaitDatabase as GaitDatabase,
    Take as Take,
    TakeKey as TakeKey,
    build_database as build_database,
)
# (data exports go here)

# --- synthetic walker (issue 4) --------------------------------------------------------------
from ._synthetic import (
    JOINT_RANGES as JOINT_RANGES,
    SYNTHETIC_JOINTS as SYNTHETIC_JOINTS,
    SYNTHETIC_STYLES as SYNTHETIC_STYLES,
    SyntheticSubject as SyntheticSubject,
    synthetic_database as synthetic_database,
    synthetic_skeleton as synthetic_skeleton,
    synthetic_subject as synthetic_subject,
    synthetic_take as synthetic_take,
)
# (synthetic exports go here)

# --- core numerics: features, HSMM, MLPG (issue 2) ------------------------------------------
from ._hsmm import LeftRightHSMM as LeftRightHSMM, concatenate as concatenate
# (core exports go here)
from ._features import delta_features as delta_features, window_valid_mask as window_valid_mask
from ._duration import duration_log_pmf as duration_log_pmf
from ._mlpg import mlpg as mlpg
from ._forward_backward import (
    HSMMPosterior as HSMMPosterior,
    ViterbiPath as ViterbiPath,
    hsmm_log_likelihood as hsmm_log_likelihood,
    hsmm_posterior as hsmm_posterior,
    hsmm_viterbi as hsmm_viterbi,
    observation_log_likelihood as observation_log_likelihood,
)

# --- gait model, training, adaptation (issue 5) --------------------------------------------
from ._model import HTS_WINDOWS as HTS_WINDOWS, GaitModel as GaitModel
# (training exports go here)
from ._em import (
    EMProgress as EMProgress,
    take_features as take_features,
    train_average_model as train_average_model,
)
from ._adaptation import (
    AdaptationConfig as AdaptationConfig,
    GaitTransform as GaitTransform,
    adapt as adapt,
    adapt_all as adapt_all,
    adaptive_training as adaptive_training,
    apply_transform as apply_transform,
    select_model as select_model,
    train_gait_models as train_gait_models,
)
from .io.model_file import (
    load_model as load_model,
    load_model_metadata as load_model_metadata,
    save_model as save_model,
)

# --- synthesis, interpolation, control (issue 6) --------------------------------------------
# (synthesis exports go here)
from ._interpolation import interpolate as interpolate, mix as mix
from ._synthesis import (
    SynthesisArrays as SynthesisArrays,
    SynthesizedWalk as SynthesizedWalk,
    integer_durations as integer_durations,
    measure_slip as measure_slip,
    state_durations as state_durations,
    synthesize as synthesize,
    synthesize_arrays as synthesize_arrays,
    synthesize_walk as synthesize_walk,
    walk_labels as walk_labels,
)
from ._root import root_trajectory as root_trajectory, stance_foot_slip as stance_foot_slip
from ._limits import (
    JointLimits as JointLimits,
    apply_joint_limits as apply_joint_limits,
    count_limit_violations as count_limit_violations,
    learn_joint_limits as learn_joint_limits,
)
from ._control import (
    SpeedFit as SpeedFit,
    estimate_interp as estimate_interp,
    estimate_mix as estimate_mix,
    fit_interp_to_speed as fit_interp_to_speed,
    relaxed_speed as relaxed_speed,
    step_duration_statistics as step_duration_statistics,
    step_durations as step_durations,
    walking_speed as walking_speed,
)
from ._batch import synthesize_batch as synthesize_batch

__version__ = "0.1.0"
