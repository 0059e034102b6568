"""The finished, tested code that the RLlib Dict-Obs Course teaches, one module per concept.

- :mod:`course_utils.envs`: the dict CartPole and its registration (Gymnasium and RLlib).
- :mod:`course_utils.camera_env`: notebook 07's multi-modal CartPole (a camera image, the
  velocities, the previous action), built on the dict CartPole.
- :mod:`course_utils.models`: the per-key dict encoder (a branch for every common sub-space),
  its DQN catalog, the flattened baseline.
- :mod:`course_utils.replay`, :mod:`course_utils.dqn`: the NumPy replay buffer for dict
  observations and RLlib's DQN training from it (``CourseDQN``).
- :mod:`course_utils.training`: DQN hyperparameters, the RLlib config, the training loop.
- :mod:`course_utils.evaluation`: greedy rollouts and the Ray-free exported policy.
- :mod:`course_utils.analysis`, :mod:`course_utils.ablation`, :mod:`course_utils.deployment`:
  notebook 05's statistics, key ablations and latency.
- :mod:`course_utils.pretrained`: the agent notebook 04 falls back to.
- :mod:`course_utils.rendering`, :mod:`course_utils.plotting`, :mod:`course_utils.diagram`:
  GIFs, learning curves and signal plots, network diagrams.
- :mod:`course_utils.profiling`: where a training iteration's time goes.
- :mod:`course_utils.ray_session`: a small local Ray, always shut down (or a cluster's address).
- :mod:`course_utils.cluster`, :mod:`course_utils.tuning`: notebook 06's one-node cluster
  started with ``ray start --head``, and its Ray Tune sweep.
- :mod:`course_utils.checkers`: the notebooks' exercise checkers.
- :mod:`course_utils.doctor`: the machine check; ``python -m course_utils`` is the command line.
"""

__version__ = "0.1.0"
