"""The finished, tested code that the RLlib Dict-Obs Course teaches, one module per concept.

- :mod:`course_utils.envs`: the dict CartPole, its registration (Gymnasium and RLlib) and the
  course's env registry (every course env id, its observation space and reward threshold).
- :mod:`course_utils.camera_env`: notebook 07's multi-modal CartPole (a camera image, the
  velocities, the previous action), built on the dict CartPole.
- :mod:`course_utils.models`: the per-key dict encoder (a branch for every common sub-space),
  its catalogs, the flattened baseline, the module a config builds.
- :mod:`course_utils.replay`, :mod:`course_utils.dqn`: the NumPy replay buffer for dict
  observations and RLlib's DQN training from it (``CourseDQN``);
  :mod:`course_utils.rllib_internals`: the private RLlib names that relies on, and the pin check.
- :mod:`course_utils.settings`, :mod:`course_utils.run`: what every algorithm's settings share
  (env, seed, budget) with their command-line options and the settings-to-RLlib table type; the
  training loop for any algorithm.
- :mod:`course_utils.training`, :mod:`course_utils.ppo`: DQN's and PPO's settings, config tables,
  builders and ``train`` / ``train_ppo``.
- :mod:`course_utils.evaluation`: greedy rollouts; :mod:`course_utils.deployment`: the Ray-free
  exported policy, its observation checks and latency.
- :mod:`course_utils.analysis`, :mod:`course_utils.ablation`: notebook 05's statistics and key
  ablations.
- :mod:`course_utils.pretrained`: the agent notebook 04 falls back to.
- :mod:`course_utils.rendering`, :mod:`course_utils.plotting`, :mod:`course_utils.diagram`:
  GIFs, learning curves and signal plots, network descriptions and diagrams.
- :mod:`course_utils.profiling`: where a training iteration's time goes.
- :mod:`course_utils.ray_session`: a small local Ray, always shut down (or a cluster's address).
- :mod:`course_utils.cluster`, :mod:`course_utils.tuning`: notebook 06's one-node cluster
  started with ``ray start --head``, and its Ray Tune sweep.
- :mod:`course_utils.checkers`: the notebooks' exercise checkers.
- :mod:`course_utils.doctor`: the machine check; ``python -m course_utils`` is the command line.
"""

__version__ = "0.1.0"
