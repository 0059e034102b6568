"""The finished, tested code that the RLlib Dict-Obs Course teaches, one module per concept.

- :mod:`course_utils.envs`: the dict CartPole and its registration.
- :mod:`course_utils.ray_session`: a small local Ray, always shut down.
"""

__version__ = "0.1.0"
