"""Every private RLlib (and Ray) name the course relies on, and the check of RLlib's version.

RLlib may rename or drop a private name (one starting with ``_``, or an undocumented
attribute) in any release. :data:`PRIVATE_NAMES` lists each one the course's code and tests
use, where RLlib defines it and why the course needs it, as read in RLlib :data:`READ_IN`;
``tests/test_rllib_internals.py`` checks that each is still at its line in the installed RLlib
and still used where listed. To move to another RLlib: change the pin in ``pyproject.toml``,
re-read every entry below in the new version, update it and :data:`READ_IN`.

:func:`require_pinned_rllib` refuses any other RLlib with one message; :mod:`course_utils.dqn`
calls it when imported (the training code, and through it notebooks 04-08, import that).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata

from packaging.requirements import Requirement

DISTRIBUTION = "rllib-dict-obs-course"
"""The course's installed distribution, whose requirements (from ``pyproject.toml``) pin Ray."""

READ_IN = "2.61.0"
"""The RLlib (Ray) version every entry of :data:`PRIVATE_NAMES` was read in."""


@dataclasses.dataclass(frozen=True)
class PrivateName:
    """One private RLlib or Ray name the course uses.

    ``owner`` is what it belongs to, e.g. ``"Checkpointable (method)"``; ``defined_at`` is
    ``file:line`` below ``site-packages`` in RLlib :data:`READ_IN`; ``used_in`` is the
    course's file that uses it, and ``why`` says what for.
    """

    name: str
    owner: str
    defined_at: str
    used_in: str
    why: str


PRIVATE_NAMES: tuple[PrivateName, ...] = (
    PrivateName(
        "_create_local_replay_buffer_if_necessary",
        "Algorithm (method)",
        "ray/rllib/algorithms/algorithm.py:4513",
        "course_utils/dqn.py",
        "CourseDQN overrides it so that the algorithm's setup builds the DictReplayBuffer "
        "as self.local_replay_buffer.",
    ),
    PrivateName(
        "_uses_new_env_runners",
        "synchronous_parallel_sample (keyword)",
        "ray/rllib/execution/rollout_ops.py:29",
        "course_utils/dqn.py",
        "CourseDQN.training_step samples episodes from the new API stack's env runners.",
    ),
    PrivateName(
        "_return_metrics",
        "synchronous_parallel_sample (keyword)",
        "ray/rllib/execution/rollout_ops.py:30",
        "course_utils/dqn.py",
        "CourseDQN.training_step gets the env runners' metrics with the episodes.",
    ),
    PrivateName(
        "_check_component",
        "Checkpointable (method)",
        "ray/rllib/utils/checkpoints.py:601",
        "course_utils/dqn.py",
        "CourseDQN.get_state adds the replay state only when the components asked for "
        "include it (as RLlib's own components do).",
    ),
    PrivateName(
        "_training_step_new_api_stack",
        "DQN (method)",
        "ray/rllib/algorithms/dqn/dqn.py:643",
        "course_utils/dqn.py",
        "CourseDQN.training_step is written after it (re-read it to keep the two in step).",
    ),
    PrivateName(
        "rng",
        "EpisodeReplayBuffer (undocumented attribute)",
        "ray/rllib/utils/replay_buffers/episode_replay_buffer.py:176",
        "course_utils/training.py",
        "seed_replay_buffer seeds the generator RLlib's episode buffers sample with, which "
        "RLlib leaves unseeded.",
    ),
    PrivateName(
        "_get_encoder_config",
        "Catalog (classmethod, RLlib's hook for a custom encoder)",
        "ray/rllib/core/models/catalog.py:231",
        "course_utils/models.py",
        "DictEncoderCatalogMixin overrides it with the dict encoder; the checkers of the "
        "catalog exercises (checkers/base.py, models.py, multimodal.py) call the learner's.",
    ),
    PrivateName(
        "_forward",
        "Model (method, RLlib's hook for a custom model)",
        "ray/rllib/core/models/base.py:157",
        "course_utils/models.py",
        "DictEncoder and ConvertedInputEncoder implement it.",
    ),
    PrivateName(
        "_make_batch_if_necessary",
        "Learner (method)",
        "ray/rllib/core/learner/learner.py:1677",
        "course_utils/profiling.py",
        'PHASES times the "episodes to batch" phase by this function.',
    ),
    PrivateName(
        "_update",
        "TorchLearner (method)",
        "ray/rllib/core/learner/torch/torch_learner.py:518",
        "course_utils/profiling.py",
        'PHASES times the "network update" phase by this function.',
    ),
    PrivateName(
        "_global_registry",
        "ray.tune.registry (module attribute)",
        "ray/tune/registry.py:296",
        "course_utils/checkers/envs.py",
        "The env checkers look up the creator a learner registered with RLlib.",
    ),
    PrivateName(
        "ray._common.deprecation",
        "Ray's private module (its logger's name)",
        "ray/_common/deprecation.py:14",
        "course_utils/ray_session.py",
        "quiet_rllib_notices silences the deprecation notice RLlib's own RLModule "
        "constructor logs there on every run.",
    ),
    PrivateName(
        "ray_current_cluster",
        "get_ray_address_file (the file name)",
        "ray/_common/utils.py:363",
        "course_utils/cluster.py",
        "ADDRESS_FILE: the head's address, read from the file `ray start` writes.",
    ),
    PrivateName(
        "_learner",
        "LearnerGroup (attribute: the local learner)",
        "ray/rllib/core/learner/learner_group.py:154",
        "tests/test_dqn.py",
        "Tests read the trained module of a local learner (test_models.py, test_ppo.py too).",
    ),
    PrivateName(
        "_env_to_module_connector",
        "AlgorithmConfig (attribute)",
        "ray/rllib/algorithms/algorithm_config.py:2222",
        "tests/test_models.py",
        "Tests check which connector configure_model set.",
    ),
    PrivateName(
        "_model_config",
        "AlgorithmConfig (attribute)",
        "ray/rllib/algorithms/algorithm_config.py:4260",
        "tests/test_models.py",
        "A test checks that a DQN config gets no vf_share_layers key.",
    ),
    PrivateName(
        "ENABLE_RAY_CLUSTER",
        "ray._private.ray_constants (module constant)",
        "ray/_private/ray_constants.py:674",
        "course_utils/ray_session.py",
        "Off while a local session starts, so that Ray gives the node 127.0.0.1 and every "
        "server of it listens on loopback only (read once, at import, from an env variable).",
    ),
    PrivateName(
        "DEFAULT_STORAGE_PATH",
        "ray.tune.trainable.trainable (imported constant)",
        "ray/tune/trainable/trainable.py:706",
        "course_utils/ray_session.py",
        "Pointed at a temporary folder in a session, so that an Algorithm built outside Tune "
        "leaves no empty ~/ray_results/<timestamp> folder behind.",
    ),
    PrivateName(
        "_global_node",
        "ray._private.worker (module attribute: the node this driver started)",
        "ray/_private/worker.py:1404",
        "course_utils/ray_session.py",
        "Its get_session_dir_path() names the session folder of the local Ray a session "
        "started, removed after the shutdown (Ray keeps every session's folder for good).",
    ),
)
"""Every private RLlib or Ray name the course uses, read in RLlib :data:`READ_IN`."""


def pinned_ray() -> Requirement:
    """The course's requirement on Ray (``ray[rllib]==...``) from its installed metadata
    (a ``RuntimeError`` if the package is not installed or pins no Ray)."""
    fix = "Fix: run `make install` (or `pip install -e .`) in the course folder."
    try:
        lines = importlib.metadata.requires(DISTRIBUTION) or []
    except importlib.metadata.PackageNotFoundError as error:
        raise RuntimeError(
            f"The course's package {DISTRIBUTION} is not installed, so the RLlib version it "
            f"needs is unknown. {fix}"
        ) from error
    for line in lines:
        requirement = Requirement(line)
        if requirement.name == "ray" and requirement.marker is None:
            return requirement
    raise RuntimeError(f"The installed {DISTRIBUTION} requires no ray version. {fix}")


def require_pinned_rllib() -> None:
    """Refuses to go on with an RLlib (Ray) other than the one ``pyproject.toml`` pins.

    The course uses the private names of :data:`PRIVATE_NAMES`, which another RLlib may
    have changed; without this check, such a change would surface as a deep traceback in
    the middle of training. The ``RuntimeError`` names both versions and the fix.
    """
    import ray

    requirement = pinned_ray()
    if not requirement.specifier.contains(ray.__version__, prereleases=True):
        raise RuntimeError(
            f"The course needs RLlib (Ray) {requirement.specifier}, the version pyproject.toml "
            f"pins, but Ray {ray.__version__} is installed. CourseDQN uses private RLlib names "
            "read in the pinned version (course_utils/rllib_internals.py). Fix: run "
            "`make install` (or `pip install -e .`) in the course folder, which installs the "
            "pinned versions."
        )
